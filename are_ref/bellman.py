"""Robust Bellman operators of agent i: the public names, re-exported from where they live.

The operators are split by structure in :mod:`are_ref.operators` (its module docstring has the formulas of
Eq. 5, 6 and 13, ``docs/formulation.md``, ``docs/tabular.md``): nominal and ``rectangular`` in
:mod:`are_ref.operators.rectangular`, ``sequential`` in :mod:`are_ref.operators.sequential`, ``pooled`` in
:mod:`are_ref.operators.pooled`, the environment's rows in :mod:`are_ref.operators.environment`. The stage
max-min polished to a certified bracket is :func:`are_ref.stage_polish.stage_max_min`; the prepared agent problem
is :class:`are_ref.problem.AgentProblem`.
"""

from __future__ import annotations

from are_ref.operators import (
    FAST_ENV_MIN_ENTRIES,
    BellmanResult,
    EnvironmentResult,
    action_values,
    environment_worst_case,
    evaluate,
    evaluation_operator,
    is_contraction,
    nominal_operator,
    optimality_operator,
    optimise,
    pooled_phi,
    problem_action_values,
)
from are_ref.problem import AgentProblem
from are_ref.sets import PooledPhi
from are_ref.stage_polish import StageBound, stage_max_min

__all__ = [
    "FAST_ENV_MIN_ENTRIES",
    "AgentProblem",
    "BellmanResult",
    "EnvironmentResult",
    "PooledPhi",
    "StageBound",
    "action_values",
    "environment_worst_case",
    "evaluate",
    "evaluation_operator",
    "is_contraction",
    "nominal_operator",
    "optimality_operator",
    "optimise",
    "pooled_phi",
    "problem_action_values",
    "stage_max_min",
]
