"""Exact tabular solvers on finite games: robust evaluation, robust best response, the exploitability
certificate, and the ARE solver (``docs/tabular.md``). The Bellman operators themselves live in
:mod:`are_ref.operators` (one module per structure, applied to a prepared :class:`are_ref.problem.AgentProblem`).
"""

from tabular.are import METHODS, AREResult, is_zero_sum, solve_are
from tabular.best_response import BestResponseResult, robust_best_response
from tabular.cli import add_solve_parser, run_solve
from tabular.evaluate import EvaluationResult, robust_evaluate
from tabular.exploitability import ExploitabilityResult, robust_exploitability

__all__ = [
    "AREResult",
    "BestResponseResult",
    "EvaluationResult",
    "ExploitabilityResult",
    "METHODS",
    "add_solve_parser",
    "is_zero_sum",
    "robust_best_response",
    "robust_evaluate",
    "robust_exploitability",
    "run_solve",
    "solve_are",
]
