"""proofs_check: a numerical audit of every formal claim of the ARE paper.

Each claim is a function ``check_*(*, quick=False, seed=0, out_dir=None) -> list[Verdict]`` that states the
claim, tests it by computation under each reading of the paper's definitions (``docs/formulation.md``) and
returns one :class:`Verdict` per reading: ``holds``, ``equality``, ``fails`` (with the smallest counterexample
found saved as a game file) or ``inconclusive``. :data:`CLAIMS` maps the claim ids to the checks;
:func:`run_audit` runs them and writes the report; ``are-ref check`` (:mod:`proofs_check.cli`) is the command
line. ``docs/audit.md`` is the project's account of each claim and of the verdicts.
"""

from __future__ import annotations

from collections.abc import Callable

from proofs_check.contraction import check_thm32
from proofs_check.entropy_claims import check_eq7, check_eq23, check_eq27, check_eq89
from proofs_check.equilibrium import check_thm36
from proofs_check.gradients import check_eq17, check_eq18, check_eq19
from proofs_check.report import AuditReport, run_audit
from proofs_check.sets import check_lemma33, check_thm34
from proofs_check.verdict import VERDICTS, Verdict

__all__ = [
    "CLAIMS",
    "VERDICTS",
    "AuditReport",
    "Verdict",
    "run_audit",
    "check_thm32",
    "check_lemma33",
    "check_thm34",
    "check_thm36",
    "check_eq7",
    "check_eq89",
    "check_eq17",
    "check_eq18",
    "check_eq19",
    "check_eq23",
    "check_eq27",
]

#: claim id → its check, in the order of the paper
CLAIMS: dict[str, Callable[..., list[Verdict]]] = {
    "thm3.2": check_thm32,
    "lemma3.3": check_lemma33,
    "thm3.4": check_thm34,
    "thm3.6": check_thm36,
    "eq7": check_eq7,
    "eq8-9": check_eq89,
    "eq17": check_eq17,
    "eq18": check_eq18,
    "eq19": check_eq19,
    "eq23": check_eq23,
    "eq27": check_eq27,
}
