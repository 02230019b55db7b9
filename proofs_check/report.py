"""The audit run: every claim's check in turn, records written as each finishes, the Markdown report.

:func:`run_audit` runs the checks of :data:`proofs_check.CLAIMS` (or a subset), and after each claim writes,
all atomically: ``OUT/records/CLAIM.json`` (that claim's verdicts), ``OUT/report.json`` (every verdict so far)
and ``OUT/audit.md`` (the report so far, with the plots the checks drew into ``OUT``). A crash therefore loses
at most the claim being checked; a check that raises is recorded as ``inconclusive`` with the error, its
traceback in ``OUT/records/CLAIM.error.txt``, and the audit goes on.
"""

from __future__ import annotations

import platform
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from proofs_check.verdict import Verdict, atomic_write_text, write_records

__all__ = ["AuditReport", "run_audit", "format_table", "render_markdown", "CLAIM_STATEMENTS"]

Check = Callable[..., list[Verdict]]

#: claim id → (the claim, where the paper states and proves it)
CLAIM_STATEMENTS: dict[str, tuple[str, str]] = {
    "thm3.2": (
        "The robust Bellman operator T (Eq. 6) is a γ-contraction: ‖TV₁ − TV₂‖∞ ≤ γ‖V₁ − V₂‖∞, so the robust "
        "value function exists and is unique.",
        "Theorem 3.2, Appendix A.1",
    ),
    "lemma3.3": (
        "The hierarchical uncertainty set is a subset of the general product set: U_H ⊆ U_G (Eq. 11).",
        "Lemma 3.3, Appendix A.2",
    ),
    "thm3.4": (
        "For any policy and state, the worst-case value under U_H is no worse than under U_G: "
        "inf_{U_H} V ≥ inf_{U_G} V (Eq. 12).",
        "Theorem 3.4, Appendix A.3",
    ),
    "thm3.6": (
        "With finite S and A and compact convex sets, an ARE (Def. 3.5, Eq. 13) exists.",
        "Theorem 3.6, Appendix A.4",
    ),
    "eq7": (
        "H(s'|s) = E_{a∼π} H(s'|s, a) + H(a|s): the next-state entropy splits into environmental and "
        "interaction uncertainty.",
        "Eq. 7, §3.2",
    ),
    "eq8-9": (
        "The sets of Eq. 8 (interaction) and Eq. 9 (environment) are centred on the nominal model: at "
        "radius 0 the robust game is the nominal one.",
        "Eq. 8–9, §3.2 (and §4's use of ρ as noise level)",
    ),
    "eq17": (
        "∇_θ J_i = E_{ζ_π̃}[π_i/(π_i + δ_i) ∇_θ log π_i · Q] (the agent's policy gradient).",
        "Eq. 17, derivation in Appendix A.5",
    ),
    "eq18": (
        "∇_ω J_i = E_{ζ_π̃}[∇_ω δ_i / (π_i + δ_i) · Q] (the interaction adversary's gradient).",
        "Eq. 18, Appendix A.5",
    ),
    "eq19": (
        "∇_ξ J_i ≈ E_τ[(Σ_t ∇_ξ log P_ξ(s_{t+1}|s_t, a_t)) J_i(τ)] (the environment adversary's gradient).",
        "Eq. 19, Appendix A.5",
    ),
    "eq23": ("H(s'|s, a) = ½ log((2πe)^d |σ²|) for the Gaussian dynamics model.", "Eq. 23, §3.4"),
    "eq27": ("H(a|s) ≈ −(1/K) Σ_k log ∏_i P(a_i^k|o_i) with K sampled joint actions.", "Eq. 27, §3.4"),
}

#: the plots a claim's check draws into the output folder
CLAIM_PLOTS: dict[str, tuple[str, ...]] = {
    "thm3.2": ("thm3.2-ratios.png",),
    "thm3.4": ("thm3.4-gaps.png",),
    "eq27": ("eq27-mc-entropy.png",),
}


@dataclass(frozen=True)
class AuditReport:
    """The outcome of :func:`run_audit`.

    Attributes:
        verdicts: every verdict, claim by claim in the order run.
        claims: the claim ids run.
        seed, quick: the run's settings.
        out_dir: where the records, report and counterexamples are.
        runtime_s: wall-clock seconds of the whole audit.
        timings: seconds per claim.
        errors: claim id → error message, for checks that raised.
    """

    verdicts: tuple[Verdict, ...]
    claims: tuple[str, ...]
    seed: int
    quick: bool
    out_dir: str
    runtime_s: float
    timings: dict[str, float] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def markdown_path(self) -> str:
        return str(Path(self.out_dir) / "audit.md")

    def by_claim(self, claim: str) -> list[Verdict]:
        return [v for v in self.verdicts if v.claim == claim]


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def format_table(verdicts: Sequence[Verdict], base: str | Path | None = None) -> str:
    """A plain-text table: claim, reading, verdict, evidence, counterexample file."""
    rows = [("claim", "reading", "verdict", "evidence", "counterexample")]
    for v in verdicts:
        ce = "-"
        if v.counterexample:
            ce = v.counterexample
            if base is not None:
                try:
                    ce = str(Path(v.counterexample).relative_to(Path(base)))
                except ValueError:
                    pass
        rows.append((v.claim, v.reading, v.verdict, _fmt(v.evidence), ce))
    widths = [max(len(r[c]) for r in rows) for c in range(5)]
    widths[1] = min(widths[1], 60)
    lines = []
    for k, r in enumerate(rows):
        cells = [r[c] if c != 1 or len(r[c]) <= 60 else r[c][:57] + "..." for c in range(5)]
        lines.append("  ".join(cell.ljust(widths[c]) for c, cell in enumerate(cells)).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def render_markdown(
    verdicts: Sequence[Verdict],
    *,
    out_dir: Path,
    seed: int,
    quick: bool,
    runtime_s: float,
    claims: Sequence[str],
    timings: dict[str, float],
    errors: dict[str, str],
    complete: bool,
) -> str:
    """The Markdown report (``OUT/audit.md``)."""
    flag = " --quick" if quick else ""
    cmd = f"are-ref check{flag} --claims {','.join(claims)} --seed {seed} --out {out_dir}"
    lines = [
        "# are-ref: numerical audit of the paper's formal claims",
        "",
        f"Command: `{cmd}`  ",
        f"Python {platform.python_version()}, {'quick' if quick else 'full'} run, seed {seed}, "
        f"{runtime_s:.1f} s{'' if complete else ' so far (the audit is still running or was interrupted)'}.",
        "",
        "Verdicts: **holds** (held on every case, strictly somewhere for inequalities), **equality** (held "
        "only "
        "with equality: nothing gained), **fails** (a counterexample was found; game files under "
        "`counterexamples/`, each with a `.witness.json` holding what else is needed to re-check it), "
        "**inconclusive** (the computation could not decide). The definitions and readings are in "
        "`docs/formulation.md`; the project's account of each claim in `docs/audit.md`.",
        "",
        "| claim | reading | verdict | evidence | counterexample |",
        "|---|---|---|---|---|",
    ]
    for v in verdicts:
        ce = "–"
        if v.counterexample:
            try:
                rel = Path(v.counterexample).relative_to(out_dir)
            except ValueError:
                rel = Path(v.counterexample)
            ce = f"[`{rel}`]({rel})"
        reading = v.reading.replace("|", "\\|")
        lines.append(f"| {v.claim} | {reading} | **{v.verdict}** | {_fmt(v.evidence)} | {ce} |")
    lines.append("")
    for claim in claims:
        statement, where = CLAIM_STATEMENTS.get(claim, ("", ""))
        lines += [f"## {claim}: {where}", "", f"*Claim.* {statement}", ""]
        if claim in errors:
            lines += [f"The check raised an error: `{errors[claim]}`.", ""]
        if claim in timings:
            lines += [f"Checked in {timings[claim]:.1f} s.", ""]
        for v in verdicts:
            if v.claim == claim:
                lines.append(f"- `{v.reading}`: **{v.verdict}**. {v.detail}")
        lines.append("")
        for plot in CLAIM_PLOTS.get(claim, ()):
            if (out_dir / plot).exists():
                lines += [f"![{plot}]({plot})", ""]
    return "\n".join(lines) + "\n"


def run_audit(
    claims: Sequence[str] | None = None,
    quick: bool = False,
    seed: int = 0,
    out_dir: str | Path = "runs/audit",
    *,
    progress: bool = True,
) -> AuditReport:
    """Run the checks of ``claims`` (default: all of :data:`proofs_check.CLAIMS`, in order).

    Raises:
        ValueError: for an unknown claim id (the message lists the valid ones).
    """
    from proofs_check import CLAIMS

    chosen = list(CLAIMS) if claims is None else list(claims)
    unknown = [c for c in chosen if c not in CLAIMS]
    if unknown:
        raise ValueError(f"unknown claim(s) {', '.join(unknown)}; the claims are: {', '.join(CLAIMS)}")
    out = Path(out_dir)
    (out / "records").mkdir(parents=True, exist_ok=True)
    for claim in chosen:  # a previous run's records of these claims must not outlive this run's
        for stale in (out / "records" / f"{claim}.json", out / "records" / f"{claim}.error.txt"):
            stale.unlink(missing_ok=True)
    verdicts: list[Verdict] = []
    timings: dict[str, float] = {}
    errors: dict[str, str] = {}
    t0 = time.perf_counter()
    iterator: Sequence[str] = chosen
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(chosen, desc="audit", unit="claim", file=sys.stderr, leave=False)
        iterator = bar
    for claim in iterator:
        if bar is not None:
            bar.set_postfix_str(claim)
        check: Check = CLAIMS[claim]
        t = time.perf_counter()
        try:
            got = list(check(quick=quick, seed=seed, out_dir=out))
        except Exception as exc:  # noqa: BLE001 - one failing check must not lose the others
            msg = f"{type(exc).__name__}: {exc}"
            errors[claim] = msg
            atomic_write_text(out / "records" / f"{claim}.error.txt", traceback.format_exc())
            got = [Verdict(claim, "(check raised)", "inconclusive", 0.0, f"the check raised {msg}", None)]
        timings[claim] = time.perf_counter() - t
        verdicts += got
        write_records(out / "records" / f"{claim}.json", got)
        write_records(out / "report.json", verdicts)
        done = claim == chosen[-1]
        atomic_write_text(
            out / "audit.md",
            render_markdown(
                verdicts,
                out_dir=out,
                seed=seed,
                quick=quick,
                runtime_s=time.perf_counter() - t0,
                claims=chosen,
                timings=timings,
                errors=errors,
                complete=done,
            ),
        )
    if bar is not None:
        bar.close()
    return AuditReport(
        verdicts=tuple(verdicts),
        claims=tuple(chosen),
        seed=seed,
        quick=quick,
        out_dir=str(out),
        runtime_s=time.perf_counter() - t0,
        timings=timings,
        errors=errors,
    )
