"""are-ref: the Aleatoric Robust Equilibrium, computed exactly on finite games.

The numpy-first core: the finite robust Markov game (:class:`Game`, its file format), entropies, the uncertainty
sets (:class:`UncertaintySpec`) with exact batched inner solvers (:func:`worst_case`, :func:`solve_stage`) and
their cvxpy references.
"""

from are_ref import games
from are_ref.entropy import gaussian_entropy, kl_divergence, shannon_entropy
from are_ref.game import PROB_ATOL, AgentView, Game, load_game, validate_policy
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
    "StageResult",
    "UncertaintySpec",
    "WorstCaseResult",
    "gaussian_entropy",
    "games",
    "in_set",
    "kl_divergence",
    "load_game",
    "set_divergence",
    "shannon_entropy",
    "solve_stage",
    "solve_stage_cvxpy",
    "validate_policy",
    "worst_case",
    "worst_case_cvxpy",
    "__version__",
]
