"""The cross-validation suite: checks 1–3 for every (game, family, learner), one record each, the learned policies
saved (:mod:`deep.crossval`)."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from are_ref import Game, UncertaintySpec
from are_ref.io import write_atomic
from deep.crossval.checks import (
    CheckResult,
    HierarchyRecord,
    TrainCurve,
    check_adversaries,
    check_critic,
    hierarchy_values,
    train_end_to_end,
)
from deep.crossval.exact import mu_value
from deep.crossval.settings import (
    DEFAULT_GAMES,
    E2E_GAMMA,
    E2E_RHO,
    LEARNERS,
    ROBUST_LEARNERS,
    SUITE_BUDGETS,
    SUITE_FAMILIES,
    e2e_setting,
    learner_structure,
    make_game,
    reward_range,
    spec_for,
)


@dataclass(frozen=True)
class CrossvalRecord:
    """One (game, family, learner) of the suite.

    Attributes
    ----------
    game, family, learner : what was run.
    structure : the structure the learner trained and was checked under (``sequential`` or ``rectangular``;
        :func:`~deep.crossval.settings.learner_structure`).
    value_error : the largest absolute error of checks 1–2 (adversaries, critic) against the tabular oracle;
        NaN for the baselines (no ARE adversaries to check).
    exploitability : robust exploitability (:func:`tabular.robust_exploitability`, total over agents) of the
        learned ``tabular_policy`` under the learner's spec (:func:`spec_for`).
    reward_range : ΔR of the game (the tolerances are fractions of it).
    policy_file : the ``.npz`` of the learned policy (``agent_0``, … arrays of shape (S, A_i)), "" if not saved.
    """

    game: str
    family: str
    learner: str
    structure: str
    value_error: float
    exploitability: float
    reward_range: float
    policy_file: str


@dataclass(frozen=True)
class SuiteEntry:
    """A record with what the report needs beyond it (checks, curves, the tabular reference)."""

    record: CrossvalRecord
    checks: tuple[CheckResult, ...]
    curve: TrainCurve
    reference_value: float
    """Agent 0's μ₀-weighted robust value at the tabular ARE (:func:`tabular.solve_are`): the curve's line."""


def write_policy_npz(policy: Sequence[np.ndarray], path: str | Path) -> Path:
    """Save a joint policy atomically (:func:`are_ref.io.write_atomic`) as ``agent_0``, ``agent_1``, … arrays of
    shape (S, A_i); returns the path."""
    arrays: dict[str, Any] = {f"agent_{i}": np.asarray(a, dtype=np.float64) for i, a in enumerate(policy)}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return write_atomic(path, buf.getvalue())


def _random_table(game: Game, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """A fixed critic table of the reward scale and a full-support random policy (for checks 1–2)."""
    span = reward_range(game)
    q = rng.uniform(-span, span, size=np.shape(game.rewards)) / (1 - game.gamma) * 0.5
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    return q, pol


def _reference_value(game: Game, spec: UncertaintySpec) -> float:
    from tabular import solve_are

    res = solve_are(game, spec)
    return mu_value(game, list(res.policy), spec)


def run_crossval(
    games: Sequence[str] = DEFAULT_GAMES,
    families: Sequence[str] = SUITE_FAMILIES,
    learners: Sequence[str] = LEARNERS,
    quick: bool = False,
    out_dir: str | Path = "runs/crossval",
    seed: int = 0,
    *,
    progress: bool | None = False,
    entries: list[SuiteEntry] | None = None,
    structure: str = "sequential",
    hierarchy: bool = True,
    checks12: bool = True,
) -> list[CrossvalRecord]:
    """Run the suite: for every (game, family, learner), checks 1–2 (robust learners, ρ = :data:`RHO`, the game's
    own γ) and check 3 (γ = :data:`E2E_GAMMA`, ρ = :data:`E2E_RHO`, the budget and config of
    :func:`~deep.crossval.settings.e2e_setting`: :data:`E2E_EPISODES` episodes, more on ``zerosum:…``), the learned
    policy saved under ``out_dir``. ``quick`` shrinks the budgets (``make demo``). ``entries``, if given, receives
    the full :class:`SuiteEntry` of each record (for the report). ``progress``: a bar on stderr — True always,
    False never, None when stderr is a terminal (:func:`are_ref.cli_args.progress_bar`).

    ``structure``: ARE-AC (and the one-source ablations, and the baselines' certificate) train and are checked
    under it; GUM always under ``rectangular`` (:func:`~deep.crossval.settings.learner_structure`). Check 1 under
    ``sequential`` gives the nominal critic its own random table (from a second stream of ``seed``). ``hierarchy``:
    on every game of the run (and family) whose sequential and rectangular values of check 2's policy differ, also
    :func:`~deep.crossval.checks.hierarchy_values` at ρ = :data:`E2E_RHO` — written to
    ``out_dir/hierarchy.md`` and ``out_dir/hierarchy.json``. ``checks12=False``: check 3 only (no checks 1–2,
    no hierarchy; ``are-ref crossval --suite e2e``)."""
    from are_ref.cli_args import progress_bar

    for lr in learners:
        if lr not in LEARNERS:
            raise ValueError(f"unknown learner {lr!r}: expected one of {', '.join(LEARNERS)}")
    out = Path(out_dir)
    jobs = [(g, f, lr) for g in games for f in families for lr in learners]
    records: list[CrossvalRecord] = []
    rng = np.random.default_rng(seed)
    rng_nominal = np.random.default_rng([seed, 1])
    tables: dict[tuple[str, str], list[np.ndarray]] = {}
    bar = progress_bar(jobs, enabled=progress, desc="crossval", unit="run", dynamic_ncols=True)
    refs: dict[tuple[str, str, str], float] = {}
    for gname, family, lname in bar:
        bar.set_postfix(game=gname, family=family, learner=lname)
        game = make_game(gname)
        checks: list[CheckResult] = []
        adv_steps, critic_steps = (100, 40) if quick else SUITE_BUDGETS.get(gname.split(":")[0], (300, 120))
        if checks12 and lname in ROBUST_LEARNERS:
            q, pol = _random_table(game, rng)
            q_nominal, _ = _random_table(game, rng_nominal)
            tables.setdefault((gname, family), pol)
            checks.append(check_adversaries(game, q, pol, learner=lname, family=family, steps=adv_steps, seed=seed,
                                            structure=structure, q_nominal=q_nominal))
            checks.append(check_critic(game, pol, learner=lname, family=family, steps=critic_steps, seed=seed,
                                       structure=structure))
        e2e_game = make_game(gname, gamma=E2E_GAMMA)
        e2e_spec = spec_for(lname, family, E2E_RHO, structure)
        setting = e2e_setting(gname, lname, quick=quick)
        curve = train_end_to_end(e2e_game, learner=lname, family=family, rho=E2E_RHO, seed=seed,
                                 episodes=setting.episodes, structure=structure, extra=setting.overrides or None)
        key = (gname, family, e2e_spec.label())
        if key not in refs:
            refs[key] = _reference_value(e2e_game, e2e_spec)
        safe = gname.replace(":", "-")
        path = write_policy_npz(curve.policy, out / "policies" / f"{safe}__{family}__{lname}.npz")
        rec = CrossvalRecord(
            game=gname, family=family, learner=lname, structure=learner_structure(lname, structure),
            value_error=max((c.error for c in checks), default=math.nan),
            exploitability=curve.final_exploitability, reward_range=reward_range(game), policy_file=str(path),
        )
        records.append(rec)
        if entries is not None:
            entries.append(SuiteEntry(rec, tuple(checks), curve, refs[key]))
    bar.close()
    if hierarchy and checks12:
        rows = []
        for (gname, family), pol in tables.items():
            game = make_game(gname)
            steps = (40 if quick else SUITE_BUDGETS.get(gname.split(":")[0], (300, 120))[1])
            if _structures_differ(game, pol, family):
                rows.append(hierarchy_values(game, pol, family=family, rho=E2E_RHO, steps=steps, seed=seed))
        write_hierarchy(rows, out)
    return records


def _structures_differ(game: Game, policy: Sequence[np.ndarray], family: str) -> bool:
    """Whether agent 0's sequential and rectangular values of ``policy`` differ (at ρ = E2E_RHO, by 1e-6 ΔR)."""
    seq = mu_value(game, policy, spec_for("are_ac", family, E2E_RHO, "sequential"))
    rect = mu_value(game, policy, spec_for("are_ac", family, E2E_RHO, "rectangular"))
    return abs(seq - rect) > 1e-6 * reward_range(game)


def hierarchy_table(rows: Sequence[HierarchyRecord]) -> str:
    """The markdown table of :func:`~deep.crossval.checks.hierarchy_values` records."""
    lines = ["| game | family | tabular V_seq | tabular V_rect | V_seq − V_rect | ARE-AC (sequential) | GUM "
             "(rectangular) |", "|-|-|-:|-:|-:|-:|-:|"]
    for r in rows:
        lines.append(f"| {r.game} | {r.family} | {r.v_sequential:.4f} | {r.v_rectangular:.4f} | {r.gap:.4f} | "
                     f"{r.are_ac:.4f} | {r.gum:.4f} |")
    return "\n".join(lines)


def write_hierarchy(rows: Sequence[HierarchyRecord], out: str | Path) -> Path:
    """``out/hierarchy.md`` and ``out/hierarchy.json`` (atomic): agent 0's μ₀-weighted values of check 2's policy
    at ρ = E2E_RHO, exact under both structures and learned by ARE-AC and GUM."""
    out = Path(out)
    head = (f"# The hierarchy where it can be checked exactly\n\nAgent 0's μ₀-weighted robust value of check 2's "
            f"fixed policy (ρ = {E2E_RHO} for both sources, the game's γ): exact (tabular) under `sequential` and "
            "`rectangular`, and as ARE-AC (sequential) and GUM (rectangular) learned it (critic and adversaries "
            "trained as in check 2). Games where the two exact values coincide are left out.\n\n")
    write_atomic(out / "hierarchy.json", json.dumps([{**asdict(r), "gap": r.gap} for r in rows], indent=1) + "\n")
    return write_atomic(out / "hierarchy.md", head + hierarchy_table(rows) + "\n")


def records_json(records: Sequence[CrossvalRecord]) -> str:
    """The records as a JSON list (NaN → null), one object per record with exactly the record's keys."""

    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return json.dumps([{k: clean(v) for k, v in asdict(r).items()} for r in records], indent=2)
