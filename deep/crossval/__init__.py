r"""Cross-validation of the deep learners against the exact tabular ARE on small finite games (issues 6, 12).

On a finite game the adversaries of Alg. 1 (Eq. 18–19) target a fixed point of ``docs/formulation.md``: the
``sequential`` one (ARE-AC's default: the interaction adversary answers the nominal critic Q_nom, the environment
adversary the robust one, Eq. 9–10) or the ``rectangular`` one (GUM, and ARE-AC with ``structure="rectangular"``:
both answer the robust critic), and the tabular solvers of :mod:`tabular` are the oracle of each. Every check takes
``structure`` (:func:`~deep.crossval.settings.learner_structure`: GUM is always rectangular). Three checks, each a
pure function returning a record, each able to fail (under ``sequential`` check 1's interaction error is against
the exact first stage min_q π^T Q_nom q with Q_nom a second fixed table, check 2's reference the exact sequential
evaluation of :func:`tabular.robust_evaluate`, check 3's certificate the *lower bound* that
:func:`tabular.robust_exploitability` gives for ``sequential`` — its best response is a search):

1. **Adversaries** (:func:`check_adversaries`). A fixed critic table Q_i(s, a) (a :class:`TableCritic` in place of the
   critic network) and a fixed joint policy π (a :class:`TablePolicy` in place of the actor). The learner's own
   adversary networks are trained by its own nature step (``_nature_losses``: Eq. 18 then Eq. 19) on the full sweep
   of (s, a) pairs. Then, for every agent and state,

   .. math::

       \Big|\, \mathbb E_{\pi_i \otimes q_\omega} Q_i(s) - \min_{q \in U(\nu_i(s), \rho_{int})} \pi_i(s)^\top Q_i(s)\, q
       \Big| \le 0.01\,\Delta R,

   and for every (s, a), with V̲_i the learner's interaction-perturbed value of the table,
   |P̄_ξ · V̲_i − min_{p ∈ U(P(s,a), ρ_env)} p · V̲_i| ≤ 0.01 ΔR. The exact sides are :func:`are_ref.worst_case`,
   computed from the numpy arrays (not from the learner's tables). ΔR = max R − min R over all agents.
2. **Critic** (:func:`check_critic`). The policy fixed, the learner's critic network trained by its own target
   (``robust_targets``: both adversaries in the target, Eq. 20–21) and its own adversaries, full-sweep batches,
   until the fixed point; compared with the exact robust Q of :func:`tabular.robust_evaluate`,
   Q̲_i(s, a) = R_i(s, a) + γ min_{p ∈ U(P(s,a), ρ_env)} p · V_i^π, within 0.02 ΔR.
3. **End to end** (:func:`train_end_to_end`). A learner trained from scratch by the loop of Alg. 1
   (:func:`deep.train.run_episode` on a :class:`~deep.envs.tabular.TabularEnv`); its ``tabular_policy`` is certified
   by :func:`tabular.robust_exploitability` under the spec of the learner (ARE-AC/GUM: both sources, EOM:
   interaction off, IOM: environment off; baselines: ARE-AC's spec). The bound 0.05 ΔR is asserted for ARE-AC on
   the games with a unique ARE (:data:`E2E_GAMES`, at γ = :data:`E2E_GAMMA`, ρ = :data:`E2E_RHO`, kl), on the
   *last* policy (no averaging), with the two-timescale config :data:`E2E_OVERRIDES` — nature's scores kept at
   O(1) by ``score_penalty`` — and :data:`E2E_EPISODES` episodes; the baselines are reported beside it.

Why these tolerances: the sets are exact by construction (:mod:`deep.adversary`), so the adversary error is pure
optimisation error of a small network on a handful of inputs (1 %); the critic adds function approximation of a
fixed point whose values scale as ΔR/(1 − γ), hence 2 %; a learned equilibrium adds the actor's dynamics, 5 %.

One workaround, local to this module: checks 1–2 use the exact H(ν_i) for the entropy family instead of the
Eq. 27 Monte Carlo estimate (``docs/crossval.md``, finding 2). The adversaries' gradient is
:func:`deep.adversary.kl_ball_tilt`'s own (implicit through β, with a small fixed-β share).

:func:`run_crossval` runs the suite and returns one :class:`CrossvalRecord` per (game, family, learner);
:mod:`deep.crossval_cli` is the command line (``are-ref crossval``). ``docs/crossval.md`` has the measured numbers.

The package, one concept a module (each imports only those above it in this list):

- :mod:`deep.crossval.settings`: the suite's games, the spec of each learner, the tolerances and the budgets;
- :mod:`deep.crossval.harness`: fixed tables in place of the networks, and the learners built on a finite game;
- :mod:`deep.crossval.exact`: the exact references, from the game's numpy arrays, and the certified bracket of a
  ``sequential`` exploitability (:func:`exploitability_bracket`);
- :mod:`deep.crossval.checks`: checks 1–3;
- :mod:`deep.crossval.suite`: the suite over (game, family, learner), its records and the saved policies.
"""

from __future__ import annotations

from deep.crossval.checks import (
    CheckResult,
    CriticRun,
    HierarchyRecord,
    TrainCurve,
    check_adversaries,
    check_critic,
    hierarchy_values,
    train_critic,
    train_end_to_end,
)
from deep.crossval.exact import (
    ExploitabilityBracket,
    exact_robust_q,
    exploitability_bracket,
)
from deep.crossval.harness import (
    TableCritic,
    TablePolicy,
)
from deep.crossval.settings import (
    ADVERSARY_TOL,
    BASELINES,
    CRITIC_TOL,
    DEFAULT_GAMES,
    E2E_EPISODE_LENGTH,
    E2E_EPISODES,
    E2E_FAMILY,
    E2E_GAMES,
    E2E_GAMMA,
    E2E_OVERRIDES,
    E2E_RHO,
    E2E_SUITE,
    E2E_SUITE_GENERAL,
    E2E_SUITE_ZERO_SUM,
    E2E_ZERO_SUM_EPISODES,
    E2E_ZERO_SUM_OVERRIDES,
    EXPLOITABILITY_TOL,
    HIERARCHY_GAME,
    LEARNERS,
    QUICK_E2E_EPISODES,
    RHO,
    ROBUST_LEARNERS,
    STRUCTURES,
    SUITE_BUDGETS,
    SUITE_FAMILIES,
    SUITES,
    E2ESetting,
    e2e_setting,
    gamble,
    learner_structure,
    make_game,
    reward_range,
    spec_for,
)
from deep.crossval.suite import (
    CrossvalRecord,
    SuiteEntry,
    hierarchy_table,
    records_json,
    run_crossval,
    write_hierarchy,
    write_policy_npz,
)

__all__ = [
    "ADVERSARY_TOL",
    "BASELINES",
    "CRITIC_TOL",
    "CheckResult",
    "CriticRun",
    "CrossvalRecord",
    "DEFAULT_GAMES",
    "E2E_EPISODES",
    "E2E_FAMILY",
    "E2E_EPISODE_LENGTH",
    "E2E_GAMES",
    "E2E_GAMMA",
    "E2E_OVERRIDES",
    "E2E_RHO",
    "E2E_SUITE",
    "E2E_SUITE_GENERAL",
    "E2E_SUITE_ZERO_SUM",
    "E2E_ZERO_SUM_EPISODES",
    "E2E_ZERO_SUM_OVERRIDES",
    "E2ESetting",
    "EXPLOITABILITY_TOL",
    "ExploitabilityBracket",
    "HIERARCHY_GAME",
    "HierarchyRecord",
    "LEARNERS",
    "QUICK_E2E_EPISODES",
    "RHO",
    "ROBUST_LEARNERS",
    "STRUCTURES",
    "SUITE_BUDGETS",
    "SUITE_FAMILIES",
    "SUITES",
    "e2e_setting",
    "SuiteEntry",
    "TableCritic",
    "TablePolicy",
    "TrainCurve",
    "check_adversaries",
    "check_critic",
    "exact_robust_q",
    "exploitability_bracket",
    "gamble",
    "hierarchy_table",
    "hierarchy_values",
    "learner_structure",
    "make_game",
    "records_json",
    "reward_range",
    "run_crossval",
    "spec_for",
    "train_critic",
    "train_end_to_end",
    "write_hierarchy",
    "write_policy_npz",
]
