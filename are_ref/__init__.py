"""are-ref: the Aleatoric Robust Equilibrium, computed exactly on finite games.

The numpy-first core: the finite robust Markov game (:class:`Game`, its file format), entropies, the uncertainty
sets (:class:`UncertaintySpec`; the families in :mod:`are_ref.sets`) with exact batched inner solvers
(:func:`worst_case`, :func:`solve_stage`) and their cvxpy references, and the Bellman operators by structure
(:mod:`are_ref.operators`) on a prepared agent problem (:class:`are_ref.problem.AgentProblem`). The module map is
``docs/architecture.md``.
"""

from are_ref import games
from are_ref.entropy import gaussian_entropy, kl_divergence, shannon_entropy
from are_ref.game import PROB_ATOL, AgentView, Game, load_game, validate_policy
from are_ref.sets import SetFamily, get_family, register_family, validate_radius
from are_ref.spec import FAMILIES, STRUCTURES, UncertaintySpec
from are_ref.stage import StageResult, solve_stage, solve_stage_cvxpy
from are_ref.worst_case import WorstCaseResult, in_set, set_divergence, worst_case, worst_case_cvxpy

__version__ = "0.1.0"

__all__ = [
    "AgentView",
    "FAMILIES",
    "Game",
    "PROB_ATOL",
    "STRUCTURES",
    "SetFamily",
    "StageResult",
    "UncertaintySpec",
    "WorstCaseResult",
    "gaussian_entropy",
    "games",
    "get_family",
    "in_set",
    "kl_divergence",
    "load_game",
    "register_family",
    "set_divergence",
    "shannon_entropy",
    "solve_stage",
    "solve_stage_cvxpy",
    "validate_policy",
    "validate_radius",
    "worst_case",
    "worst_case_cvxpy",
    "__version__",
]
