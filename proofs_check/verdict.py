"""The audit's records: one :class:`Verdict` per (claim, reading), and crash-safe writing of them.

A verdict is one of

- ``"holds"``: the claim held on every case tried (and, for an inequality or an inclusion, strictly
  somewhere);
- ``"equality"``: it held, but only with equality everywhere (the inequality or inclusion gains nothing);
- ``"fails"``: a case was found where it is false; the smallest such case is saved as a game file
  (``Game.save``, loadable by ``are-ref solve``) when the claim is about games;
- ``"inconclusive"``: the computation could not decide (a solver did not certify, a dependency is missing).

``evidence`` is the one number behind the verdict (a ratio, a gap, a relative error: the ``detail`` sentence
says which), ``counterexample`` the path of the saved game or ``None``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

# The project's one atomic writer (path first; fsync; the umask's mode), under the name the audit's modules use.
from are_ref.io import write_atomic as atomic_write_text

__all__ = [
    "VERDICTS",
    "VerdictKind",
    "Verdict",
    "atomic_write_text",
    "write_records",
    "read_records",
    "verdict_from_record",
]

VerdictKind = Literal["holds", "equality", "fails", "inconclusive"]
VERDICTS: tuple[str, ...] = ("holds", "equality", "fails", "inconclusive")


@dataclass(frozen=True)
class Verdict:
    """The outcome of testing one claim under one reading.

    Attributes:
        claim: the claim id, e.g. ``"thm3.2"`` (see :data:`proofs_check.CLAIMS`).
        reading: which reading of the paper's definitions, e.g. ``"rectangular/kl"`` or
            ``"pooled-vs-rectangular/entropy"``.
        verdict: one of :data:`VERDICTS`.
        evidence: the figure behind the verdict (finite float; ``detail`` names it).
        detail: one or two sentences: what was computed, on how many cases, what was found.
        counterexample: path of the saved counterexample game (``.json``), or ``None``.
    """

    claim: str
    reading: str
    verdict: VerdictKind
    evidence: float
    detail: str
    counterexample: str | None = None

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {', '.join(VERDICTS)}, got {self.verdict!r}")
        ev = float(self.evidence)
        if math.isnan(ev):
            raise ValueError(f"{self.claim} [{self.reading}]: evidence is NaN; give a finite figure")
        object.__setattr__(self, "evidence", ev)

    def to_record(self) -> dict[str, Any]:
        """The JSON record: keys ``claim``, ``reading``, ``verdict``, ``evidence``, ``counterexample``,
        ``detail``. Infinite evidence is written as the strings ``"inf"``/``"-inf"`` (JSON has no inf)."""
        ev: float | str = self.evidence
        if math.isinf(self.evidence):
            ev = "inf" if self.evidence > 0 else "-inf"
        return {
            "claim": self.claim,
            "reading": self.reading,
            "verdict": self.verdict,
            "evidence": ev,
            "counterexample": self.counterexample,
            "detail": self.detail,
        }


def verdict_from_record(record: dict[str, Any]) -> Verdict:
    """Inverse of :meth:`Verdict.to_record`."""
    ev = record["evidence"]
    return Verdict(
        claim=record["claim"],
        reading=record["reading"],
        verdict=record["verdict"],
        evidence=float(ev),
        detail=record.get("detail", ""),
        counterexample=record.get("counterexample"),
    )


def write_records(path: str | os.PathLike[str], verdicts: Iterable[Verdict]) -> None:
    """Write verdicts as a JSON list of records (atomically)."""
    atomic_write_text(path, json.dumps([v.to_record() for v in verdicts], indent=2) + "\n")


def read_records(path: str | os.PathLike[str]) -> list[Verdict]:
    """Read a JSON list written by :func:`write_records`."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of verdict records")
    return [verdict_from_record(r) for r in data]


def summarise(values: Sequence[float]) -> str:
    """'min …, median …, max …' of a non-empty sequence (for detail sentences)."""
    if not values:
        return "no values"
    s = sorted(values)
    return f"min {s[0]:.3g}, median {s[len(s) // 2]:.3g}, max {s[-1]:.3g}"
