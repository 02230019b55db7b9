"""The deep learners against the exact tabular ARE (:mod:`deep.crossval`, issue 6).

Small random games (S ≤ 3, ≤ 3 actions) keep every example to a few seconds on one thread; the full suite and its
numbers are in ``docs/crossval.md``.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from are_ref import games
from deep.crossval import (
    ADVERSARY_TOL,
    CRITIC_TOL,
    E2E_EPISODES,
    E2E_GAMES,
    E2E_GAMMA,
    E2E_RHO,
    EXPLOITABILITY_TOL,
    CrossvalRecord,
    check_adversaries,
    check_critic,
    e2e_setting,
    exact_robust_q,
    exploitability_bracket,
    make_game,
    reward_range,
    spec_for,
    train_end_to_end,
    write_policy_npz,
)
from deep.crossval_cli import add_crossval_parser

torch.set_num_threads(1)

SETTINGS = settings(max_examples=2, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def small_problems(draw: st.DrawFn) -> tuple:
    """A seeded random game (S ≤ 3, 2–3 actions per agent), a fixed critic table of the game's value scale and a
    full-support policy; valid by construction."""
    seed = draw(st.integers(0, 10_000))
    n_states = draw(st.integers(1, 3))
    n_actions = draw(st.integers(2, 3))
    game = games.make("random", n_states=n_states, n_actions=n_actions, seed=seed, gamma=0.8)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3.0, 3.0, size=np.shape(game.rewards))
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    family = draw(st.sampled_from(["kl", "entropy"]))
    return game, q, pol, family


@SETTINGS
@given(small_problems())
def test_adversaries_reach_exact_worst_case(problem: tuple) -> None:
    """Property: on a fixed critic table, ARE-AC's interaction adversary δ_ω and environment adversary P_ξ, trained
    by the learner's own nature step, reach the exact worst case (are_ref.worst_case) within 1 % of ΔR."""
    game, q, pol, family = problem
    res = check_adversaries(game, q, pol, learner="are_ac", family=family, steps=150, seed=0)
    assert res.tolerance == pytest.approx(ADVERSARY_TOL * reward_range(game))
    assert set(res.detail) == {"interaction", "environment"}
    assert res.passed, res


@SETTINGS
@given(small_problems())
def test_critic_reaches_robust_fixed_point(problem: tuple) -> None:
    """Property: with the policy fixed, ARE-AC's critic trained by its robust target and its adversaries reaches
    tabular.robust_evaluate's robust Q-values within 2 % of ΔR."""
    game, _, pol, family = problem
    res = check_critic(game, pol, learner="are_ac", family=family, steps=50, seed=0)
    assert res.tolerance == pytest.approx(CRITIC_TOL * reward_range(game))
    assert res.passed, res


def test_score_penalty_keeps_the_worst_case() -> None:
    """Property: nature's score penalty (AREACConfig.score_penalty, used by check 3) only bounds the scale of the
    tilt scores, so the adversaries still reach the exact worst case (check 1) on a three-action game."""
    game = make_game("random:4:2:3")
    rng = np.random.default_rng(4)
    q = rng.uniform(-3.0, 3.0, size=np.shape(game.rewards))
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    res = check_adversaries(game, q, pol, steps=150, extra={"score_penalty": 0.1})
    assert res.passed, res


def test_wrong_sign_adversary_is_caught() -> None:
    """Property: an adversary trained in the wrong direction (ascending agent i's value) fails the same check."""
    game = make_game("random:3:2:3")
    rng = np.random.default_rng(3)
    q = rng.uniform(-3.0, 3.0, size=np.shape(game.rewards))
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    good = check_adversaries(game, q, pol, steps=100)
    bad = check_adversaries(game, q, pol, steps=100, sabotage="wrong_sign")
    assert good.passed, good
    assert not bad.passed and bad.error > 5 * bad.tolerance, bad


def test_critic_without_adversary_is_caught() -> None:
    """Property: a critic whose target drops nature (a nominal critic) fails the same check."""
    game = games.make("random", n_states=2, n_actions=2, seed=5, gamma=0.8)
    rng = np.random.default_rng(5)
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    good = check_critic(game, pol, steps=50)
    bad = check_critic(game, pol, steps=50, sabotage="no_adversary")
    assert good.passed, good
    assert not bad.passed, bad


def test_ablation_specs_and_reference() -> None:
    """Property: the ablations are checked against the tabular structure and sources they stand for (EOM:
    interaction off, IOM: environment off, GUM: both), and with the environment off the exact robust Q is the
    nominal expectation of the robust value."""
    assert spec_for("eom", "kl").rho_int is None and spec_for("eom", "kl").rho_env is not None
    assert spec_for("iom", "kl").rho_env is None and spec_for("iom", "kl").rho_int is not None
    gum = spec_for("gum", "entropy")
    assert gum.rho_int is not None and gum.rho_env is not None and gum.structure == "rectangular"
    game = make_game("two_state")
    pol = [np.full((2, 2), 0.5), np.full((2, 2), 0.5)]
    q = exact_robust_q(game, pol, spec_for("iom", "kl"))
    from tabular import robust_evaluate

    v = robust_evaluate(game, pol, 0, spec_for("iom", "kl")).values
    np.testing.assert_allclose(q[0], game.rewards[0] + game.gamma * game.transitions @ v, atol=1e-9)


@pytest.mark.parametrize("learner", ["eom", "iom", "gum"])
def test_ablation_adversaries(learner: str) -> None:
    """Property: each ablation's adversaries reach the exact worst case of the sources it keeps."""
    game = make_game("random:2:2:2")
    rng = np.random.default_rng(2)
    q = rng.uniform(-3.0, 3.0, size=np.shape(game.rewards))
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    res = check_adversaries(game, q, pol, learner=learner, steps=100)
    expected = {"eom": {"environment"}, "iom": {"interaction"}, "gum": {"interaction", "environment"}}[learner]
    assert set(res.detail) == expected
    assert res.passed, res


def test_cli_quick_json_and_policies(tmp_path) -> None:
    """Property: ``crossval --quick`` on one game writes the report, one JSON record per (game, family, learner)
    with exactly the record's keys, and .npz policies of shape (S, A_i) per agent."""
    parser = argparse.ArgumentParser(prog="are-ref")
    sub = parser.add_subparsers(dest="command")
    add_crossval_parser(sub)
    out, js = tmp_path / "cv", tmp_path / "cv.json"
    args = parser.parse_args(["crossval", "--quick", "--games", "matching_pennies", "--learners", "maddpg",
                              "--out", str(out), "--json", str(js), "--no-progress"])
    assert args.func(args) == 0
    records = json.loads(js.read_text())
    keys = set(CrossvalRecord.__dataclass_fields__)
    assert len(records) == 1 and set(records[0]) == keys
    assert records[0]["value_error"] is None and math.isfinite(records[0]["exploitability"])
    game = make_game("matching_pennies")
    with np.load(records[0]["policy_file"]) as z:
        assert sorted(z.files) == ["agent_0", "agent_1"]
        for i, c in enumerate(game.action_counts):
            assert z[f"agent_{i}"].shape == (game.n_states, c)
            np.testing.assert_allclose(z[f"agent_{i}"].sum(axis=1), 1.0, atol=1e-9)
    assert (out / "report.md").exists() and list((out / "curves").glob("*.png"))
    assert records[0]["structure"] == "sequential" and (out / "hierarchy.md").exists()
    assert parser.parse_args(["crossval", "--structure", "rectangular"]).structure == "rectangular"
    with pytest.raises(SystemExit):
        parser.parse_args(["crossval", "--structure", "pooled"])


@pytest.mark.parametrize("name", E2E_GAMES)
def test_end_to_end_certificate(name: str, tmp_path) -> None:
    """Property: ARE-AC trained from scratch (seeded) yields a tabular policy whose robust exploitability is a
    certificate: finite, ≥ 0, reproduced from the saved .npz by an independent tabular.robust_exploitability."""
    from tabular import robust_exploitability

    game = make_game(name, gamma=E2E_GAMMA)
    curve = train_end_to_end(game, learner="are_ac", episodes=12, episode_length=10, evals=2, seed=0)
    assert len(curve.exploitability) == 2 and all(e >= -1e-9 and math.isfinite(e) for e in curve.exploitability)
    path = write_policy_npz(curve.policy, tmp_path / "p.npz")
    with np.load(path) as z:
        pol = [z[f"agent_{i}"] for i in range(game.n_agents)]
    again = robust_exploitability(game, pol, spec_for("are_ac", "kl", E2E_RHO)).total
    assert again == pytest.approx(curve.final_exploitability, abs=1e-9)


@pytest.mark.parametrize("name", E2E_GAMES)
def test_end_to_end_exploitability_bound(name: str) -> None:
    """Property (check 3): ARE-AC trained from scratch by Alg. 1's loop (seed 0, E2E_EPISODES × 20 steps,
    γ = 0.5, ρ = 0.5, kl) reaches a robust exploitability — tabular.robust_exploitability of its final
    tabular_policy — of at most 5 % of the reward range on a game with a unique ARE."""
    game = make_game(name, gamma=E2E_GAMMA)
    curve = train_end_to_end(game, learner="are_ac", seed=0)
    assert curve.episodes[-1] == E2E_EPISODES
    assert curve.final_exploitability <= EXPLOITABILITY_TOL * reward_range(game), curve.exploitability


@pytest.mark.parametrize("name", E2E_GAMES)
def test_end_to_end_bound_catches_a_wrong_nature(name: str) -> None:
    """Property: the same run with nature ascending its objective (sabotage="wrong_sign": the critic's target and
    the actor face a best case instead of the worst) misses the same bound, so the check can fail."""
    game = make_game(name, gamma=E2E_GAMMA)
    curve = train_end_to_end(game, learner="are_ac", seed=0, sabotage="wrong_sign")
    assert curve.final_exploitability > EXPLOITABILITY_TOL * reward_range(game), curve.exploitability


def test_suite_budgets_reach_the_checks(monkeypatch, tmp_path) -> None:
    """run_crossval gives pursuit its SUITE_BUDGETS (adversary steps, critic rounds) and the other games the
    default (300, 120); the checks and the training are replaced by recorders, so only the wiring is tested."""
    import deep.crossval.suite as cv

    seen: dict[str, tuple[int, int]] = {}

    def fake_adv(game, q, pol, *, learner, family, steps, seed, structure, q_nominal):  # type: ignore[no-untyped-def]
        assert structure == "sequential" and q_nominal.shape == q.shape and not np.array_equal(q_nominal, q)
        seen[game.name] = (steps, -1)
        return cv.CheckResult("adversaries", 0.0, 1.0)

    def fake_critic(game, pol, *, learner, family, steps, seed, structure):  # type: ignore[no-untyped-def]
        seen[game.name] = (seen[game.name][0], steps)
        return cv.CheckResult("critic", 0.0, 1.0)

    class Curve:
        def __init__(self, game) -> None:  # type: ignore[no-untyped-def]
            self.policy = [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]
            self.final_exploitability = 0.0

    monkeypatch.setattr(cv, "check_adversaries", fake_adv)
    monkeypatch.setattr(cv, "check_critic", fake_critic)
    monkeypatch.setattr(cv, "train_end_to_end", lambda game, **kw: Curve(game))
    monkeypatch.setattr(cv, "_reference_value", lambda game, spec: 0.0)
    hier: list[tuple[str, int]] = []
    monkeypatch.setattr(cv, "hierarchy_values",
                        lambda game, pol, **kw: hier.append((game.name, kw["steps"])) or cv.HierarchyRecord(
                            game.name, "kl", 1.0, 0.0, 1.0, 0.0))
    records = cv.run_crossval(games=("pursuit", "matching_pennies"), families=("kl",), learners=("are_ac",),
                              out_dir=tmp_path)
    assert seen == {"pursuit": cv.SUITE_BUDGETS["pursuit"], "matching_pennies": (300, 120)}
    assert [r.structure for r in records] == ["sequential", "sequential"]
    # the hierarchy table: only pursuit's two structures differ (one-state games: the environment shifts a constant)
    assert hier == [("pursuit", cv.SUITE_BUDGETS["pursuit"][1])]
    assert "| pursuit | kl | 1.0000 | 0.0000 | 1.0000 |" in (tmp_path / "hierarchy.md").read_text()


def test_e2e_suite_games() -> None:
    """The held-out suite (issue 16): every game builds; the random ones have S in 2..6 and 2–3 actions; the
    ``zerosum:`` ones are zero-sum (R_2 = −R_1) with the kernel and R_1 of the general-sum draw of the same seed,
    the ``random:`` ones are not zero-sum; two_state and pursuit are in it."""
    from deep.crossval import E2E_SUITE, E2E_SUITE_GENERAL, E2E_SUITE_ZERO_SUM

    assert {"two_state", "pursuit"} <= set(E2E_SUITE)
    assert set(E2E_SUITE_GENERAL) | set(E2E_SUITE_ZERO_SUM) <= set(E2E_SUITE)
    sizes = set()
    for name in E2E_SUITE_GENERAL + E2E_SUITE_ZERO_SUM:
        game = make_game(name, gamma=E2E_GAMMA)
        assert 2 <= game.n_states <= 6 and all(2 <= c <= 3 for c in game.action_counts), name
        sizes.add(game.n_states)
        r = np.asarray(game.rewards)
        if name.startswith("zerosum:"):
            np.testing.assert_array_equal(r[1], -r[0])
            twin = make_game("random:" + name.split(":", 1)[1], gamma=E2E_GAMMA)
            np.testing.assert_array_equal(r[0], np.asarray(twin.rewards)[0])
            np.testing.assert_array_equal(np.asarray(game.transitions), np.asarray(twin.transitions))
        else:
            assert np.abs(r[1] + r[0]).max() > 0.1, name
    assert sizes == {2, 3, 4, 5, 6}


def test_cli_suite_e2e_runs_check_3_only(monkeypatch, tmp_path) -> None:
    """``crossval --suite e2e``: check 3 (the training and its certificate) on every game of E2E_SUITE with the
    kl family, ARE-AC and MADDPG, and no check 1–2 (the checks and the training are replaced by recorders)."""
    import deep.crossval.suite as cv
    from deep.crossval import E2E_SUITE

    def no_check(*args, **kw):
        raise AssertionError("checks 1-2 must not run under --suite")

    trained: list[tuple[str, str, str]] = []
    budgets: list[tuple[int, dict | None]] = []

    class Curve:
        def __init__(self, game, learner, family, episodes, extra) -> None:
            trained.append((game.name, learner, family))
            budgets.append((episodes, extra))
            self.policy = [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]
            self.final_exploitability = 0.0

    monkeypatch.setattr(cv, "check_adversaries", no_check)
    monkeypatch.setattr(cv, "check_critic", no_check)
    monkeypatch.setattr(cv, "train_end_to_end",
                        lambda game, *, learner, family, episodes, extra, **kw: Curve(game, learner, family,
                                                                                     episodes, extra))
    monkeypatch.setattr(cv, "_reference_value", lambda game, spec: 0.0)
    monkeypatch.setattr("deep.crossval_cli.write_report", lambda entries, out: out / "report.md")
    parser = argparse.ArgumentParser(prog="are-ref")
    add_crossval_parser(parser.add_subparsers(dest="command"))
    js = tmp_path / "e2e.json"
    args = parser.parse_args(["crossval", "--suite", "e2e", "--out", str(tmp_path / "cv"), "--json", str(js),
                              "--no-progress"])
    assert args.func(args) == 0
    records = json.loads(js.read_text())
    assert [r["game"] for r in records] == [g for g in E2E_SUITE for _ in range(2)]
    assert {(r["learner"], r["family"]) for r in records} == {("are_ac", "kl"), ("maddpg", "kl")}
    assert all(r["value_error"] is None for r in records) and len(trained) == 2 * len(E2E_SUITE)
    # the zero-sum games get their own budget and config (e2e_setting), the others check 3's defaults
    names = [g for g in E2E_SUITE for _ in range(2)]
    for name, (episodes, extra), (_, learner, _) in zip(names, budgets, trained, strict=True):
        assert (episodes, extra or {}) == (e2e_setting(name, learner).episodes, e2e_setting(name, learner).overrides)
        assert (episodes > E2E_EPISODES) == name.startswith("zerosum:")
    with pytest.raises(SystemExit):
        parser.parse_args(["crossval", "--suite", "nope"])


@pytest.mark.parametrize("name", ["random:11:2:2", "zerosum:21:2:3"])
def test_end_to_end_bound_on_multi_state_suite_games(name: str) -> None:
    """Property (check 3 beyond one state, issue 16): ARE-AC trained from scratch (seed 0, the suite's own setting
    ``e2e_setting``: E2E_EPISODES × 20 steps on the general-sum game, E2E_ZERO_SUM_EPISODES with the zero-sum
    overrides on the zero-sum one; kl, γ = ρ = 0.5, rectangular: the structure whose certificate is exact) on a
    general-sum and a zero-sum game of the held-out suite reaches a robust exploitability of at most 5 % of ΔR
    (measured 0.023 and 0.015 before the zero-sum setting, docs/crossval.md; with the actor step before issue 16,
    4e-4 / (1 + k/250), the diagnosis game random:2024:3:2 stood at 0.39)."""
    from deep.crossval import E2E_SUITE

    assert name in E2E_SUITE
    game = make_game(name, gamma=E2E_GAMMA)
    assert game.n_states >= 2
    setting = e2e_setting(name, "are_ac")
    curve = train_end_to_end(game, learner="are_ac", seed=0, structure="rectangular", episodes=setting.episodes,
                             extra=setting.overrides or None)
    assert curve.episodes[-1] == setting.episodes
    assert curve.final_exploitability <= EXPLOITABILITY_TOL * reward_range(game), curve.exploitability


def test_sequential_exploitability_bracket() -> None:
    """Property (issue 16, check 3 under ``sequential``): exploitability_bracket's upper end bounds every own
    policy's sequential gain — checked against all pure own policies, each evaluated exactly — and its lower end is
    tabular's search; the rectangular best response's gap, which is no such bound, falls below the lower end here
    (so a wrong upper end would be caught). With the environment source off the two ends coincide (exact)."""
    import itertools

    from are_ref import UncertaintySpec
    from tabular import robust_best_response, robust_evaluate

    game = games.make("random", n_states=2, n_actions=2, seed=3, gamma=0.5)
    rng = np.random.default_rng(3)
    pol = [rng.dirichlet(np.ones(2), size=2) for _ in range(2)]
    seq = UncertaintySpec(family="kl", rho_int=0.5, rho_env=0.5, structure="sequential")
    b = exploitability_bracket(game, pol, seq)
    assert not b.exact and b.lower <= b.upper
    assert b.upper == pytest.approx(float(b.per_agent_upper.sum()))
    below = []
    for i in range(2):
        v_pi = robust_evaluate(game, pol, i, seq).values
        gains = [float(np.max(robust_evaluate(game, [np.eye(2)[list(x)] if j == i else pol[j] for j in range(2)],
                                              i, seq).values - v_pi)) for x in itertools.product(range(2), repeat=2)]
        assert max(gains) <= b.per_agent_upper[i] + 1e-9
        rect = UncertaintySpec(family="kl", rho_int=0.5, rho_env=0.5, structure="rectangular")
        below.append(float(np.max(robust_best_response(game, pol, i, rect).values - v_pi)) < b.per_agent_lower[i])
    assert any(below)
    off = exploitability_bracket(game, pol, UncertaintySpec(family="kl", rho_int=0.5, rho_env=None,
                                                            structure="sequential"))
    assert off.exact and off.upper == pytest.approx(off.lower, abs=1e-8)
    with pytest.raises(ValueError):
        exploitability_bracket(game, pol, UncertaintySpec(family="kl", rho_int=None, rho_env=0.5))


def test_e2e_setting() -> None:
    """The suite's check-3 settings: the zerosum games get the zero-sum budget and overrides, filtered to each
    learner's config fields (MADDPG has no nature: no nature_steps, no score_penalty); the others the defaults;
    ``quick`` the quick budget; an unknown learner is a ValueError."""
    from deep.crossval import E2E_ZERO_SUM_EPISODES, E2E_ZERO_SUM_OVERRIDES, QUICK_E2E_EPISODES

    zs = e2e_setting("zerosum:21:2:3", "are_ac")
    assert (zs.episodes, zs.overrides) == (E2E_ZERO_SUM_EPISODES, E2E_ZERO_SUM_OVERRIDES)
    m = e2e_setting("zerosum:21:2:3", "maddpg")
    assert set(m.overrides) == {"actor_magnet", "critic_lr_decay"}
    assert e2e_setting("random:11:2:2", "are_ac").overrides == {}
    assert e2e_setting("random:11:2:2", "are_ac").episodes == E2E_EPISODES
    assert e2e_setting("zerosum:21:2:3", "gum", quick=True).episodes == QUICK_E2E_EPISODES
    with pytest.raises(ValueError, match="unknown learner"):
        e2e_setting("zerosum:21:2:3", "nope")
