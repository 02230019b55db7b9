"""``are-ref demo``: the main job on its built-in default, written as a Markdown report.

The demo walks through what the project computes, on the built-in biased rock-paper-scissors game
(Bosansky et al. 2016 §6.2; OpenSpiel's ``matrix_brps``):

1. nature's worst case of the row player's payoff under each set family and the paper's noise levels
   (ρ = 0.1, 0.5, 1.5: low, mid, high of Appendix B.2), with the certificate of each solve;
2. the robust stage game max_x min_{q ∈ U} xᵀMq (Eq. 13 at one state): the agent's robust mixed strategy, its
   guaranteed value, the best pure action's guaranteed value (mixing pays), and the duality gap;
3. the sections the other packages register (entry-point group ``are_ref.demo_sections``, read by
   :func:`demo_sections`): :mod:`tabular` adds a certified ARE of built-in games under each structure and family.

Everything is seeded and deterministic; the report is written atomically (:func:`are_ref.io.write_atomic`: a
crash leaves the previous one).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from are_ref import games
from are_ref.io import markdown_table, write_atomic
from are_ref.spec import FAMILIES
from are_ref.stage import solve_stage
from are_ref.worst_case import worst_case

__all__ = ["run_demo", "inner_table", "stage_table", "demo_sections", "NOISE_LEVELS", "SECTION_GROUP"]

#: The paper's noise levels (Appendix B.2): ρ_int = ρ_env = 0.1, 0.5, 1.5 for low, mid, high.
NOISE_LEVELS: dict[str, float] = {"low": 0.1, "mid": 0.5, "high": 1.5}


def _fmt_dist(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


def inner_table(radii: Sequence[float] = (0.0, 0.1, 0.5, 1.5)) -> tuple[list[str], list[list[Any]]]:
    """Nature's worst case of the row player's payoff in biased RPS.

    The row player mixes uniformly; costs c_j = (Mᵀx)_j are its payoffs against column action j, and the
    nominal ν is the column player's uniform mix; one row per (family, ρ).
    """
    game = games.make("biased_rps")
    M = game.rewards[0, 0]
    x = np.full(3, 1.0 / 3.0)
    nu = np.full(3, 1.0 / 3.0)
    costs = M.T @ x
    header = ["family", "ρ", "nominal value", "worst-case value", "worst-case q", "λ", "certificate gap"]
    rows: list[list[Any]] = []
    for family in FAMILIES:
        res = worst_case(np.broadcast_to(costs, (len(radii), 3)), nu, np.asarray(radii), family)
        for j, rho in enumerate(radii):
            rows.append([family, rho, float(costs @ nu), float(res.value[j]), _fmt_dist(res.p[j]),
                         float(res.multiplier[j]), float(res.gap[j])])
    return header, rows


def stage_table(radii: Sequence[float] = (0.0, 0.1, 0.5, 1.5)) -> tuple[list[str], list[list[Any]]]:
    """The robust stage game of biased RPS for the row player against a nominal column mix ν = (0.5, 0.3, 0.2)."""
    game = games.make("biased_rps")
    M = game.rewards[0, 0]
    nu = np.array([0.5, 0.3, 0.2])
    header = ["family", "ρ", "robust x", "robust value", "best pure action's value", "duality gap"]
    rows: list[list[Any]] = []
    for family in FAMILIES:
        res = solve_stage(np.broadcast_to(M, (len(radii), 3, 3)), nu, np.asarray(radii), family)
        pure = worst_case(np.broadcast_to(M, (len(radii), 3, 3)), nu, np.asarray(radii)[:, None], family)
        for j, rho in enumerate(radii):
            rows.append([family, rho, _fmt_dist(res.x[j]), float(res.value[j]), float(pure.value[j].max()),
                         float(res.gap[j])])
    return header, rows


#: The entry-point group through which a package adds a section to the demo: ``name = "module:function"`` with
#: ``function(quick: bool) -> str`` returning Markdown (see ``pyproject.toml``; tabular registers ``tabular``).
SECTION_GROUP = "are_ref.demo_sections"


def demo_sections() -> list[tuple[str, Callable[..., str]]]:
    """The registered demo sections as ``(name, function)``, in the order of their registration.

    A section whose package cannot be imported (not part of this installation) is left out: the demo then
    has only its own two sections.
    """
    out: list[tuple[str, Callable[..., str]]] = []
    for ep in entry_points(group=SECTION_GROUP):
        try:
            fn = ep.load()
        except ImportError:
            continue
        out.append((ep.name, fn))
    return out


def run_demo(out: Path, *, quick: bool = False) -> Path:
    """Run the demo, print its tables, write ``out/report.md`` and ``out/results.json``; return the report path.

    Raises ValueError before computing anything when ``out`` is an existing file (``are-ref demo`` checks the
    folder first with :func:`are_ref.cli_args.check_output_dir`). Every file gets the mode ``0o666 & ~umask``.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, not a folder for the demo's report")
    parts = ["# are-ref demo", "", "Built-in game: biased rock-paper-scissors (Bosansky et al. 2016 §6.2), "
             "row payoff M = [[0, −0.25, 0.5], [0.25, 0, −0.05], [−0.5, 0.05, 0]], equilibrium "
             "(1/16, 10/16, 5/16). Section 1: the row player mixes uniformly against a uniform column; section 2: "
             "the row player's robust reply to the nominal column mix ν = (0.5, 0.3, 0.2).", ""]
    results: dict[str, Any] = {}

    h, rows = inner_table()
    text = "## 1. Nature's worst case (the inner problem of Eq. 8 / Eq. 9)\n\n" + markdown_table(h, rows)
    text += ("\n\nBoth sets contain only ν at ρ = 0 here because ν is uniform (maximal entropy); for a "
             "non-uniform ν the `entropy` set of Eq. 8 is not anchored and already moves at ρ = 0 (section 2).")
    print(text, "\n")
    parts += [text, ""]
    results["worst_case"] = {"header": h, "rows": rows}

    h, rows = stage_table()
    text = ("## 2. The robust stage game (Eq. 13 at one state)\n\n" + markdown_table(h, rows)
            + "\n\nThe robust mixed strategy guarantees more than any pure action: nature responds to x.")
    print(text, "\n")
    parts += [text, ""]
    results["stage"] = {"header": h, "rows": rows}

    for _, make_section in demo_sections():
        section = str(make_section(quick=quick))
        print(section, "\n")
        parts += [section, ""]

    report = out / "report.md"
    write_atomic(out / "results.json", json.dumps(results, indent=2, default=str))
    write_atomic(report, "\n".join(parts))
    return report
