r"""Who the agents of each environment are, and what Table 1 measures: one table, :data:`ROLE_TABLE`.

The paper reports one number per task (Table 1: "average return"; Appendix B.2: the cumulative reward
R_total = Σ_t R^t of one episode) without saying whose return it is, and in the competitive MPE tasks the agents'
rewards differ in sign. mpe2's reward functions (``mpe2/<scenario>/<scenario>.py``, the ``agent_reward`` and
``adversary_reward`` methods) fix which role can give the signs of Table 1:

==================  ==========================================  ===============================  =================
task (registry)     rewards per step (d = Euclidean distance)   Table 1 (ARE-AC mid … MAD high)  column's role
==================  ==========================================  ===============================  =================
Keep-Away           good: −d(good, goal) ≤ 0;                   +2.32 … +0.39 (all > 0)          adversary
(simple_push)       adversary: d(good, goal) − d(adv, goal)
Physical Deception  good: d(adv, target) − min_good d(·, target) +1.34 … +0.17 (all > 0)          good (both share
(simple_adversary)  (shared by the good agents); adv: −d ≤ 0                                      one reward)
Predator-Prey       good: −10 per collision − boundary ≤ 0;     −0.74 … −1.96 (all < 0)          good (mean of 3)
(simple_tag)        adversary: +10 per collision ≥ 0
Multiwalker         shared forward/angle shaping, −100 on a     +0.12 … −5.28 (mixed)            walkers (mean)
                    fall (−110 for the walker that fell)
==================  ==========================================  ===============================  =================

So the sign alone picks the role in the three MPE columns (the only role whose reward can be positive in
Keep-Away is the adversary; the only one that can be negative in Predator-Prey is the good agents; in Physical
Deception only the good agents' can be positive). The average over all agents that ``eval/return`` reports does
not: in Keep-Away it is −½·d(adv, goal) ≤ 0, and in Predator-Prey the ±10 collision terms cancel in the sum.

Normalisation. Per step (the episode's return divided by its length, then averaged over evaluation episodes) is
the reading whose scales match Table 1: with uniform random actions at noise=mid (30 episodes of 50 steps,
``make_env(name, noise="mid", seed=111)``, reset seeds 0–29) the per-episode sums are Keep-Away adversary
+6.6 ± 37, Physical Deception good +10 ± 31, Predator-Prey good −25 (mean of the three) ± 30, Multiwalker
−11.5 ± 31, 10–50 times the magnitudes of Table 1 and with spreads over episodes ≈ 30 against Table 1's
0.05–1.1 over seeds, while per step they are +0.13, +0.20, −0.50 and −0.23, the magnitudes of Table 1.
On Multiwalker an episode that ends in a fall is shorter, so its per-step return is −100/length-scale: Table 1's
−5.28 (MADDPG, high) is reachable per step (falls within ~20 steps) and not per 50-step episode of shaping terms.
Per agent: the mean over the role's agents (the good agents of Physical Deception share one reward; Predator-Prey's
three good agents and Multiwalker's walkers do not quite).

The environments outside Table 1 (cooperative navigation, Fig. 4; the MaMuJoCo tasks, Figs. 2–3; tabular games)
have one role, all agents, measured per episode: B.2's cumulative reward. There the paper prints no numbers
to match scales against, and the rewards are cooperative (MaMuJoCo: one reward shared by all agents).

These are readings of the paper made by this project, documented in ``docs/sweeps.md``; every role's
per-episode return is logged besides (``eval/return/<role>``), so another reading can be computed from any run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "EVAL_ROLE_PREFIX",
    "EnvRoles",
    "ROLE_TABLE",
    "RoleReturns",
    "TABLE1_COLUMN",
    "TABLE1_ENVS",
    "evaluation_columns",
    "role_returns",
    "roles_of",
]

TABLE1_COLUMN = "eval/table1"
"""metrics.csv column of the headline metric (:attr:`EnvRoles.metric_role`, normalised as the table says)."""
EVAL_ROLE_PREFIX = "eval/return/"
"""metrics.csv columns ``eval/return/<role>``: each role's per-episode return, mean over its agents."""


@dataclass(frozen=True)
class EnvRoles:
    """The roles of one environment and its headline metric.

    Attributes
    ----------
    env : the registry name.
    roles : role name → agent indices (in the environment's agent order; mpe2 puts adversaries first).
    metric_role : the role whose return is the metric (Table 1's column, or the figure's curve).
    per_step : True: the metric is the episode's return divided by its length (Table 1's scale); False: the
        episode's return (B.2's cumulative reward).
    table1 : whether the environment is a column of Table 1.
    why : one line: why this role and normalisation.
    """

    env: str
    roles: Mapping[str, tuple[int, ...]]
    metric_role: str
    per_step: bool
    table1: bool
    why: str

    @property
    def n_agents(self) -> int:
        return 1 + max(i for idx in self.roles.values() for i in idx)

    @property
    def normalisation(self) -> str:
        """How the metric is normalised, in words."""
        unit = "per step (return / episode length)" if self.per_step else "per episode (sum of the rewards)"
        return f"{unit}, mean over the {self.metric_role} agent(s), mean over evaluation episodes"


_ALL3 = (0, 1, 2)

ROLE_TABLE: dict[str, EnvRoles] = {
    "simple_push": EnvRoles(
        "simple_push", {"adversary": (0,), "good": (1,)}, "adversary", True, True,
        "Keep-Away: Table 1 > 0; only the adversary's reward d(good, goal) − d(adv, goal) can be positive",
    ),
    "simple_adversary": EnvRoles(
        "simple_adversary", {"adversary": (0,), "good": (1, 2)}, "good", True, True,
        "Physical Deception: Table 1 > 0; only the good agents' reward d(adv, target) − min d(good, target) can be",
    ),
    "simple_tag": EnvRoles(
        "simple_tag", {"adversary": (0,), "good": (1, 2, 3)}, "good", True, True,
        "Predator-Prey: Table 1 < 0; only the good agents' reward (−10 per capture, boundary penalty) can be negative",
    ),
    "multiwalker": EnvRoles(
        "multiwalker", {"walkers": _ALL3}, "walkers", True, True,
        "Multiwalker: cooperative, one role; per step matches Table 1's scale (a fall ends the episode at −100)",
    ),
    "simple_spread": EnvRoles(
        "simple_spread", {"agents": _ALL3}, "agents", False, False,
        "Cooperative Navigation (Fig. 4): cooperative, B.2's cumulative reward per episode",
    ),
    **{
        name: EnvRoles(name, {"agents": tuple(range(n))}, "agents", False, False,
                       "MaMuJoCo (Figs. 2–3): one reward shared by all agents, B.2's cumulative reward per episode")
        for name, n in (("halfcheetah_2x3", 2), ("halfcheetah_6x1", 6), ("swimmer_2x1", 2), ("walker2d_2x3", 2))
    },
}
"""The documented table (see the module docstring); environments not listed have one role, all agents, per
episode (:func:`roles_of`)."""

TABLE1_ENVS: tuple[str, ...] = tuple(name for name, r in ROLE_TABLE.items() if r.table1)
"""Table 1's columns, in the paper's order: Keep-Away, Physical Deception, Predator-Prey, Multiwalker."""


def roles_of(env: str, n_agents: int | None = None) -> EnvRoles:
    """The roles of ``env``: its :data:`ROLE_TABLE` entry, else one role ``agents`` of all ``n_agents`` agents,
    per episode (ValueError when ``n_agents`` is needed and not a positive integer)."""
    entry = ROLE_TABLE.get(env)
    if entry is not None:
        return entry
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise ValueError(f"{env!r} is not in deep.envs.roles.ROLE_TABLE: give its agent count, got {n_agents!r}")
    return EnvRoles(env, {"agents": tuple(range(n_agents))}, "agents", False, False,
                    "not in the role table: all agents, per episode")


@dataclass(frozen=True)
class RoleReturns:
    """Every role's return and the headline metric over a set of episodes.

    Attributes
    ----------
    roles : the environment's :class:`EnvRoles`.
    per_role : role → per-episode return, mean over the role's agents and over the episodes.
    metric : per episode (E,): the metric role's return (mean over its agents), divided by the episode's length
        when ``roles.per_step``.
    """

    roles: EnvRoles
    per_role: Mapping[str, float]
    metric: np.ndarray

    @property
    def table1(self) -> float:
        """The headline metric: the mean of :attr:`metric` over the episodes."""
        return float(self.metric.mean())

    @property
    def table1_std(self) -> float:
        """Its standard deviation over the episodes (population, ddof 0, as ``eval/return_std``)."""
        return float(self.metric.std())


def role_returns(env: str, returns: ArrayLike, lengths: ArrayLike) -> RoleReturns:
    """Role returns of E episodes of ``env`` from their per-agent returns.

    Parameters
    ----------
    env : a registry name (or any name: one role, all agents).
    returns : (E, N) float, each episode's per-agent sum of rewards; E ≥ 1.
    lengths : (E,) int ≥ 1, each episode's number of steps.

    Raises ValueError on shapes that disagree, N not the environment's agent count, non-finite returns or a
    length below 1.
    """
    r = np.asarray(returns, dtype=np.float64)
    n = np.asarray(lengths, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] < 1:
        raise ValueError(f"returns must have shape (episodes ≥ 1, n_agents), got {r.shape}")
    if n.shape != (r.shape[0],):
        raise ValueError(f"lengths must have shape ({r.shape[0]},) (one per episode), got {n.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("returns has a non-finite entry")
    if not np.all(np.isfinite(n)) or np.any(n < 1) or np.any(n != np.round(n)):
        raise ValueError(f"lengths must be integers ≥ 1, got {n.tolist()}")
    table = roles_of(env, int(r.shape[1]))
    if table.n_agents != r.shape[1]:
        raise ValueError(f"{env}: the role table has {table.n_agents} agents, the returns {r.shape[1]}")
    per_role = {role: float(r[:, list(idx)].mean()) for role, idx in table.roles.items()}
    metric = r[:, list(table.roles[table.metric_role])].mean(axis=1)
    if table.per_step:
        metric = metric / n
    return RoleReturns(table, per_role, metric)


def evaluation_columns(env: str, returns: ArrayLike, lengths: ArrayLike) -> dict[str, float]:
    """The metrics.csv columns of one evaluation (E episodes): ``eval/return/<role>`` for every role,
    ``eval/table1`` and ``eval/table1_std`` (see :func:`role_returns` for the arguments)."""
    rr = role_returns(env, returns, lengths)
    out = {f"{EVAL_ROLE_PREFIX}{role}": v for role, v in rr.per_role.items()}
    out[TABLE1_COLUMN] = rr.table1
    out[f"{TABLE1_COLUMN}_std"] = rr.table1_std
    return out
