"""The tabular section of ``are-ref demo``: certified AREs of built-in games under each structure and family.

Registered with the demo through the entry-point group ``are_ref.demo_sections`` (``pyproject.toml``), so that
:mod:`are_ref.demo` runs it without importing this package.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from are_ref import games
from are_ref.io import markdown_table
from are_ref.spec import FAMILIES, STRUCTURES, UncertaintySpec
from tabular.are import solve_are

__all__ = ["demo_section", "comparison_rows"]

#: The paper's "mid" noise level (Appendix B.2), used for both radii.
RHO_MID = 0.5


def comparison_rows(
    game_names: Sequence[str], rho: float = RHO_MID, tol: float = 1e-6
) -> tuple[list[str], list[list[object]]]:
    """Solve each game under every structure × family at ρ_int = ρ_env = ρ; one row per solve.

    Columns: game, structure, family, method, μ₀-weighted robust value per agent, robust exploitability,
    certified (the certificate's own flag), seconds.
    """
    header = ["game", "structure", "family", "method", "robust values (μ₀-weighted)", "exploitability",
              "certified ARE", "seconds"]
    rows: list[list[object]] = []
    for name in game_names:
        game = games.make(name)
        nominal = solve_are(game, UncertaintySpec.nominal(), tol=tol)
        rows.append([name, "nominal (both off)", "-", nominal.method,
                     _values(game.initial, nominal.values), float(nominal.exploitability.total),
                     bool(nominal.converged), "-"])
        for structure in STRUCTURES:
            for family in FAMILIES:
                spec = UncertaintySpec(family=family, rho_int=rho, rho_env=rho, structure=structure)  # type: ignore[arg-type]
                t0 = time.perf_counter()
                res = solve_are(game, spec, tol=tol)
                rows.append([name, structure, family, res.method, _values(game.initial, res.values),
                             float(res.exploitability.total), bool(res.converged),
                             round(time.perf_counter() - t0, 2)])
    return header, rows


def _values(initial: np.ndarray, values: np.ndarray) -> str:
    return "(" + ", ".join(f"{float(initial @ v):.3f}" for v in values) + ")"


def demo_section(quick: bool = False) -> str:
    """Markdown for the demo report (and printed by ``are-ref demo``)."""
    names = ["matching_pennies"] if quick else ["matching_pennies", "biased_rps"]
    header, rows = comparison_rows(names)
    return (
        f"## 3. Certified AREs (Def. 3.5) at ρ_int = ρ_env = {RHO_MID} (the paper's mid level)\n\n"
        + markdown_table(header, rows)
        + "\n\nEach exploitability is the certificate Σ_i max_s (V_i^BR − V_i^π), computed by robust best "
        "responses and robust evaluations independently of the search; 'certified ARE' is True when it is "
        "below 1e-6 and every inner solve met its stopping rule."
    )
