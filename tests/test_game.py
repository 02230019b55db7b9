"""Tests of are_ref.game: validation, read-only arrays, views, relabelling and the file format."""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import games, policies

from are_ref import games as builtin
from are_ref.game import PROB_ATOL, Game, load_game, validate_policy

PROPERTY = settings(derandomize=True, deadline=None, max_examples=40)
DOC = Path(__file__).resolve().parents[1] / "docs" / "game-format.md"


def small_game(**overrides: object) -> Game:
    """A 2-agent, 2-state game with 2 and 3 actions and stochastic transitions."""
    rng = np.random.default_rng(7)
    transitions = rng.dirichlet(np.ones(2), size=(2, 2, 3))
    transitions /= transitions.sum(axis=-1, keepdims=True)
    fields: dict[str, object] = {
        "rewards": rng.uniform(-1, 1, size=(2, 2, 2, 3)),
        "transitions": transitions,
        "gamma": 0.9,
        "initial": np.array([0.25, 0.75]),
        "state_names": ("x", "y"),
        "agent_names": ("alice", "bob"),
        "action_names": (("l", "r"), ("u", "m", "d")),
        "name": "small",
    }
    fields.update(overrides)
    return Game(**fields)  # type: ignore[arg-type]


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def assert_identical(a: Game, b: Game) -> None:
    assert a == b
    for field in ("rewards", "transitions", "initial"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape and x.dtype == y.dtype == np.float64
        assert bits(x) == bits(y), field
    assert np.float64(a.gamma).tobytes() == np.float64(b.gamma).tobytes()


# ------------------------------------------------------------------------------------------------------------
# Construction
# ------------------------------------------------------------------------------------------------------------


def test_sizes_and_dtypes() -> None:
    g = small_game()
    assert (g.n_agents, g.n_states, g.action_counts, g.n_joint_actions) == (2, 2, (2, 3), 6)
    assert g.rewards.dtype == g.transitions.dtype == g.initial.dtype == np.float64
    assert isinstance(g.gamma, float)


def test_arrays_are_read_only_copies() -> None:
    rewards = np.zeros((1, 1, 2))
    transitions = np.ones((1, 2, 1))
    initial = np.ones(1)
    g = Game(rewards=rewards, transitions=transitions, gamma=0.5, initial=initial)
    for array in (g.rewards, g.transitions, g.initial):
        assert not array.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            array[...] = 0.0
    rewards[0, 0, 0] = 5.0
    assert g.rewards[0, 0, 0] == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.gamma = 0.1  # type: ignore[misc]


def test_integer_and_list_inputs_become_float64() -> None:
    g = Game(rewards=[[[1, 2]]], transitions=[[[1], [1]]], gamma=0, initial=[1])
    assert g.rewards.dtype == np.float64 and g.gamma == 0.0 and isinstance(g.gamma, float)


def test_probabilities_are_not_renormalised() -> None:
    inside = 1.0 + 0.5 * PROB_ATOL
    g = Game(rewards=np.zeros((1, 1, 1)), transitions=[[[inside]]], gamma=0.5, initial=[1.0])
    assert g.transitions[0, 0, 0] == inside
    with pytest.raises(ValueError, match="off by"):
        Game(rewards=np.zeros((1, 1, 1)), transitions=[[[1.0 + 3 * PROB_ATOL]]], gamma=0.5, initial=[1.0])


def _bad_transitions_negative() -> np.ndarray:
    t = small_game().transitions.copy()
    t[1, 0, 2] = [1.1, -0.1]
    return t


def _bad_transitions_sum() -> np.ndarray:
    t = small_game().transitions.copy()
    t[0, 1, 2] = [0.5, 0.4]
    return t


def _with_nan(field: str) -> np.ndarray:
    a = getattr(small_game(), field).copy()
    a.flat[3] = np.nan
    return a


BAD_INPUTS = [
    ({"rewards": np.zeros(3)}, r"rewards: needs shape \(N, S, A_1, \.\.\., A_N\) with at least one agent"),
    ({"rewards": np.zeros((0, 2))}, r"rewards: needs at least one agent"),
    ({"rewards": np.zeros((3, 2, 2, 3))}, r"rewards: its first axis says N = 3 agents.*N \+ 2 = 5 axes"),
    ({"rewards": np.zeros((2, 0, 2, 3))}, r"rewards: needs at least one state"),
    ({"rewards": np.zeros((2, 2, 2, 0))}, r"rewards: agent 1 has an empty action set"),
    ({"rewards": np.full((2, 2, 2, 3), "a")}, r"rewards: must hold real numbers"),
    ({"rewards": [[[1.0, 2.0]], [[1.0]]]}, r"rewards: cannot be read as a rectangular numeric array"),
    ({"rewards": np.full((2, 2, 2, 3), 1j)}, r"rewards: must hold real numbers"),
    ({"rewards": _with_nan("rewards")}, r"rewards: entries must be finite, but rewards\[0, 0, 1, 0\] = nan"),
    ({"transitions": np.ones((2, 2, 3))},
     r"transitions: must have shape \(S, A_1, \.\.\., A_N, S\) = \(2, 2, 3, 2\)"),
    ({"transitions": _with_nan("transitions")}, r"transitions: entries must be finite"),
    ({"transitions": _bad_transitions_negative()},
     r"transitions: probabilities must be >= 0, but transitions\[1, 0, 2, 1\] = -0\.1"),
    ({"transitions": _bad_transitions_sum()},
     r"transitions: each row must sum to 1.*\(0, 1, 2\).*sums to 0\.9.*off by -0\.1"),
    ({"initial": np.ones(3) / 3}, r"initial: must have shape \(S,\) = \(2,\), got \(3,\)"),
    ({"initial": [0.5, 0.6]}, r"initial: must sum to 1 within PROB_ATOL.*sums to 1\.1, off by \+0\.1"),
    ({"initial": [1.5, -0.5]}, r"initial: probabilities must be >= 0, but initial\[1\] = -0\.5"),
    ({"initial": [np.inf, 0.0]}, r"initial: entries must be finite"),
    ({"gamma": 1.0}, r"gamma: must be a finite float in \[0, 1\), got 1\.0"),
    ({"gamma": -0.1}, r"gamma: must be a finite float in \[0, 1\)"),
    ({"gamma": float("nan")}, r"gamma: must be a finite float"),
    ({"gamma": float("inf")}, r"gamma: must be a finite float"),
    ({"gamma": True}, r"gamma: must be a real number"),
    ({"gamma": "0.9"}, r"gamma: must be a real number"),
    ({"state_names": ("x",)}, r"state_names: needs 2 names \(one per state\), got 1"),
    ({"state_names": ("x", "x")}, r"state_names: duplicate name 'x' at positions 0 and 1"),
    ({"state_names": "xy"}, r"state_names: must be a sequence of 2 strings"),
    ({"agent_names": ("alice", 3)}, r"agent_names\[1\]: names must be strings"),
    ({"agent_names": ("a", "b", "c")}, r"agent_names: needs 2 names"),
    ({"action_names": (("l", "r"),)}, r"action_names: needs one sequence of names per agent \(2 in all\)"),
    ({"action_names": (("l", "r"), ("u", "m"))}, r"action_names\[1\]: needs 3 names"),
    ({"action_names": (("l", "l"), ("u", "m", "d"))}, r"action_names\[0\]: duplicate name 'l'"),
    ({"name": 5}, r"name: must be a string"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD_INPUTS, ids=[m for _, m in BAD_INPUTS])
def test_bad_input_is_a_value_error_naming_the_problem(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        small_game(**overrides)


def test_replace_revalidates() -> None:
    g = small_game()
    with pytest.raises(ValueError, match="gamma"):
        dataclasses.replace(g, gamma=1.5)
    h = g.with_rewards(np.zeros_like(g.rewards))
    assert h.rewards.sum() == 0.0
    np.testing.assert_array_equal(h.transitions, g.transitions)
    with pytest.raises(ValueError, match="rewards"):
        g.with_rewards(np.zeros((2, 2, 2, 2)))


def test_equality_is_exact_and_games_are_unhashable() -> None:
    g = small_game()
    assert g == small_game()
    assert g != small_game(gamma=0.8)
    assert g != small_game(name="other")
    assert g != small_game(rewards=g.rewards + 1e-15)
    assert g != "small"
    with pytest.raises(TypeError):
        hash(g)


def test_describe_mentions_the_summary() -> None:
    text = small_game().describe()
    for part in ("small", "agents: 2 (alice, bob)", "states: 2", "alice: 2 (l, r)", "bob: 3 (u, m, d)",
                 "discount gamma: 0.9", "transitions: stochastic", "absorbing states: 0",
                 "support 2 of 2 states"):
        assert part in text, part
    mp = builtin.make("matching_pennies").describe()
    assert "transitions: deterministic" in mp and "absorbing states: 1" in mp
    assert "matcher: [-1, 1]" in mp


# ------------------------------------------------------------------------------------------------------------
# Agent views and policies
# ------------------------------------------------------------------------------------------------------------


def _joint(agent: int, own: int, other: tuple[int, ...]) -> tuple[int, ...]:
    """The joint action with agent ``agent`` playing ``own`` and the others ``other`` (in index order)."""
    rest = list(other)
    rest.insert(agent, own)
    return tuple(rest)


@PROPERTY
@given(st.data())
def test_agent_view_matches_brute_force(data: st.DataObject) -> None:
    """Property: agent_view's (S, A_i, A_-i) arrays and joint_other's product agree entry by entry with loops
    over the joint actions, with A_-i enumerated in C order over the other agents in increasing index."""
    g = data.draw(games())
    policy = data.draw(policies(g))
    for i in range(g.n_agents):
        view = g.agent_view(i)
        others = [j for j in range(g.n_agents) if j != i]
        other_counts = [g.action_counts[j] for j in others]
        assert view.rewards.shape == (g.n_states, g.action_counts[i], int(np.prod(other_counts)))
        assert view.transitions.shape == (*view.rewards.shape, g.n_states)
        assert not view.rewards.flags.writeable and not view.transitions.flags.writeable
        q = view.joint_other(policy)
        assert q.shape == (g.n_states, view.n_other_actions)
        for b, other in enumerate(itertools.product(*[range(c) for c in other_counts])):
            assert b == (int(np.ravel_multi_index(other, other_counts)) if other_counts else 0)
            for s in range(g.n_states):
                expected_q = np.prod([policy[j][s, other[k]] for k, j in enumerate(others)])
                assert q[s, b] == pytest.approx(expected_q, rel=1e-12, abs=1e-300)
                for a in range(g.action_counts[i]):
                    joint = _joint(i, a, other)
                    assert view.rewards[s, a, b] == g.rewards[(i, s, *joint)]
                    np.testing.assert_array_equal(view.transitions[s, a, b], g.transitions[(s, *joint)])


def test_joint_other_three_agents_by_hand() -> None:
    g = builtin.make("random", n_agents=3, n_states=1, n_actions=[2, 3, 2])
    p = [np.array([[0.5, 0.5]]), np.array([[0.2, 0.3, 0.5]]), np.array([[0.1, 0.9]])]
    q = g.agent_view(0).joint_other(p)
    np.testing.assert_allclose(q[0], [0.02, 0.18, 0.03, 0.27, 0.05, 0.45])
    np.testing.assert_allclose(g.agent_view(1).joint_other(p)[0], [0.05, 0.45, 0.05, 0.45])
    assert g.agent_view(2).n_other_actions == 6 and g.agent_view(2).n_own_actions == 2


def test_single_agent_view() -> None:
    g = builtin.make("random", n_agents=1, n_states=2, n_actions=3)
    view = g.agent_view(0)
    assert view.rewards.shape == (2, 3, 1) and view.others == ()
    np.testing.assert_array_equal(view.joint_other([np.full((2, 3), 1 / 3)]), np.ones((2, 1)))


@pytest.mark.parametrize("agent", [-1, 2, 1.0, True, "0"])
def test_agent_view_rejects_bad_index(agent: object) -> None:
    with pytest.raises(ValueError, match="agent"):
        small_game().agent_view(agent)  # type: ignore[arg-type]


def test_joint_other_rejects_bad_shapes() -> None:
    view = small_game().agent_view(0)
    good = [np.full((2, 2), 0.5), np.full((2, 3), 1 / 3)]
    with pytest.raises(ValueError, match="list of 2"):
        view.joint_other(good[:1])
    with pytest.raises(ValueError, match=r"policy\[1\]: must have shape \(S, A_2\) = \(2, 3\), got \(2, 2\)"):
        view.joint_other([good[0], good[0]])


def test_validate_policy() -> None:
    g = small_game()
    good = [np.full((2, 2), 0.5), np.full((2, 3), 1 / 3)]
    out = validate_policy(g, good)
    assert all(o.dtype == np.float64 for o in out) and out[0] is not good[0]
    bad_sum = [np.array([[0.5, 0.5], [0.5, 0.6]]), good[1]]
    with pytest.raises(ValueError, match=r"policy\[0\]: each row must sum to 1.*\(1,\).*off by \+0\.1"):
        validate_policy(g, bad_sum)
    bad_sign = [good[0], np.array([[1.2, -0.2, 0.0], [1, 0, 0]])]
    with pytest.raises(ValueError, match=r"policy\[1\]: probabilities must be >= 0.*\[0, 1\] = -0\.2"):
        validate_policy(g, bad_sign)
    with pytest.raises(ValueError, match=r"policy\[1\]: must have shape \(S, A_2\) = \(2, 3\)"):
        validate_policy(g, [good[0], good[0]])
    with pytest.raises(ValueError, match="list of 2 per-agent arrays"):
        validate_policy(g, good[:1])
    with pytest.raises(ValueError, match="list of 2 per-agent arrays"):
        validate_policy(g, np.zeros((2, 2, 2)))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"policy\[0\]: entries must be finite"):
        validate_policy(g, [np.array([[np.nan, 1.0], [0.5, 0.5]]), good[1]])


# ------------------------------------------------------------------------------------------------------------
# Relabelling
# ------------------------------------------------------------------------------------------------------------


def test_relabel_matches_brute_force() -> None:
    g = builtin.make("random", n_agents=3, n_states=3, n_actions=[2, 3, 2], seed=4)
    g = dataclasses.replace(
        g,
        state_names=("p", "q", "r"),
        action_names=(("a", "b"), ("x", "y", "z"), ("u", "v")),
        initial=[0.2, 0.3, 0.5],
    )
    sigma, taus = [2, 0, 1], [[1, 0], None, [1, 0]]
    h = g.relabel(state_perm=sigma, action_perms=taus)
    full = [np.arange(c) if t is None else np.array(t) for t, c in zip(taus, g.action_counts, strict=True)]
    for k, kk in itertools.product(range(3), repeat=2):
        assert h.initial[k] == g.initial[sigma[k]]
        for b in itertools.product(*[range(c) for c in g.action_counts]):
            old = tuple(int(full[i][b[i]]) for i in range(3))
            assert h.transitions[(k, *b, kk)] == g.transitions[(sigma[k], *old, sigma[kk])]
            for j in range(3):
                assert h.rewards[(j, k, *b)] == g.rewards[(j, sigma[k], *old)]
    assert h.state_names == ("r", "p", "q")
    assert h.action_names == (("b", "a"), ("x", "y", "z"), ("v", "u"))


@PROPERTY
@given(st.data())
def test_relabel_inverse_restores_the_game(data: st.DataObject) -> None:
    """Property: relabelling by a permutation and then by its inverse gives back the identical game, and the
    identity relabelling changes nothing."""
    g = data.draw(games())
    sigma = np.array(data.draw(st.permutations(range(g.n_states))))
    taus = [np.array(data.draw(st.permutations(range(a)))) for a in g.action_counts]
    h = g.relabel(sigma, taus)
    back = h.relabel(np.argsort(sigma), [np.argsort(t) for t in taus])
    assert_identical(back, g)
    assert_identical(g.relabel(), g)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"state_perm": [0, 0]}, r"state_perm: must be a permutation of range\(2\)"),
        ({"state_perm": [0, 1, 2]}, r"state_perm: must be a permutation of range\(2\)"),
        ({"state_perm": [0.0, 1.0]}, r"state_perm: must be a permutation"),
        ({"action_perms": [None]}, r"action_perms: needs one entry"),
        ({"action_perms": [None, [0, 1]]}, r"action_perms\[1\]: must be a permutation of range\(3\)"),
    ],
)
def test_relabel_rejects_bad_permutations(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        small_game().relabel(**kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------------------


AWKWARD = np.array([0.1, 1 / 3, -0.0, 1e-300, 5e-324, np.finfo(np.float64).max, -2.5e17, 2.0 / 7])


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip_is_bit_exact(tmp_path: Path, suffix: str) -> None:
    g = small_game()
    rewards = g.rewards.copy()
    rewards.flat[: AWKWARD.size] = AWKWARD
    g = g.with_rewards(rewards)
    g = dataclasses.replace(g, gamma=0.1 + 0.2, initial=[1 / 3, 2 / 3])
    path = tmp_path / f"game{suffix}"
    g.save(path)
    assert_identical(load_game(path), g)
    assert_identical(load_game(str(path)), g)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip_without_names(tmp_path: Path, suffix: str) -> None:
    g = builtin.make("random", n_agents=3, n_states=2, n_actions=[1, 2, 3], seed=3)
    path = tmp_path / f"g{suffix}"
    g.save(path)
    assert_identical(load_game(path), g)


@PROPERTY
@given(games(), st.sampled_from([".json", ".npz"]))
def test_round_trip_property(game: Game, suffix: str) -> None:
    """Property: for every valid game, save followed by load_game gives back the identical game, bit for bit,
    in both formats."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"game{suffix}"
        game.save(path)
        assert_identical(load_game(path), game)


def test_json_is_human_readable(tmp_path: Path) -> None:
    path = tmp_path / "mp.json"
    builtin.make("matching_pennies").save(path)
    text = path.read_text()
    data = json.loads(text)
    assert data["format"] == "are-ref-game" and data["version"] == 1
    assert data["rewards"] == [[[[1.0, -1.0], [-1.0, 1.0]]], [[[-1.0, 1.0], [1.0, -1.0]]]]
    assert len(text.splitlines()) < 20


@pytest.mark.parametrize("suffix", [".txt", ".JSONL", ""])
def test_bad_suffix(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"game{suffix}"
    with pytest.raises(ValueError, match="unknown game file suffix"):
        small_game().save(path)
    path.write_text("{}")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*unknown game file suffix"):
        load_game(path)


def _json_fields() -> dict[str, object]:
    return json.loads(small_game()._to_json())


def _without(key: str) -> dict[str, object]:
    d = _json_fields()
    del d[key]
    return d


def _with(**changes: object) -> dict[str, object]:
    d = _json_fields()
    d.update(changes)
    return d


MALFORMED = [
    (_without("rewards"), r"missing field 'rewards'"),
    (_without("transitions"), r"missing field 'transitions'"),
    (_without("gamma"), r"missing field 'gamma'"),
    (_without("initial"), r"missing field 'initial'"),
    (_without("format"), r"missing field 'format'"),
    (_without("version"), r"missing field 'version'"),
    (_with(version=2), r"unknown format version 2 in field 'version'"),
    (_with(version="1"), r"field 'version' must be an integer"),
    (_with(format="other"), r"field 'format' must be 'are-ref-game'"),
    (_with(colour="blue"), r"unknown field\(s\) 'colour'"),
    (_with(gamma="0.9"), r"field 'gamma' must be a number"),
    (_with(gamma=1.0), r"gamma: must be a finite float in \[0, 1\)"),
    (_with(gamma=float("nan")), r"gamma: must be a finite float"),
    (_with(rewards=[[[[1, 2, float("inf")], [1, 2, 3]]]] * 2), r"rewards: entries must be finite"),
    (_with(rewards="zero"), r"field 'rewards' must be a nested list of numbers, got str"),
    (_with(rewards=[[[[1, 2, 3], [1, 2]]]]),
     r"field 'rewards' has a bad nested list shape: rewards\[0\]\[0\]\[1\]"),
    (_with(rewards=[[[[1, 2, 3], [1, True, 3]]]]),
     r"field 'rewards' must hold numbers, but rewards\[0\]\[0\]\[1\]\[1\] = True"),
    (_with(transitions=[[[0.5, 0.5]] * 3] * 2), r"transitions: must have shape"),
    (_with(transitions=[[[[0.5, 0.5]] * 3, [[0.5, 0.5]] * 2]] * 2),
     r"field 'transitions' has a bad nested list"),
    (_with(initial=[0.5, 0.4]), r"initial: must sum to 1 within PROB_ATOL"),
    (_with(initial="everywhere"), r"field 'initial' must be a list of numbers or \"uniform\""),
    (_with(initial=0.5), r"field 'initial' must be a nested list of numbers, got float"),
    (_with(name=3), r"field 'name' must be a string"),
    (_with(state_names="xy"), r"field 'state_names' must be null or a list of strings"),
    (_with(action_names=[["l", "r"], None]), r"field 'action_names\[1\]' must be a list of strings"),
    (_with(action_names=[["l", "r"], ["u", "m"]]), r"action_names\[1\]: needs 3 names"),
]


@pytest.mark.parametrize(("data", "message"), MALFORMED, ids=[m for _, m in MALFORMED])
def test_malformed_json_names_path_and_field(tmp_path: Path, data: dict[str, object], message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": .*" + message):
        load_game(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"format": "are-ref-game", "version": 1,', r"unreadable JSON"),
        ("", r"unreadable JSON"),
        ("[1, 2]", r"the top level must be a JSON object"),
        ('{"format": "are-ref-game", "version": 1, "gamma": 0.9}', r"missing field 'initial'"),
    ],
)
def test_unreadable_json(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": " + message):
        load_game(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.json"
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": cannot read"):
        load_game(path)
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "absent.npz")) + ": unreadable npz"):
        load_game(tmp_path / "absent.npz")


def test_initial_uniform(tmp_path: Path) -> None:
    g = builtin.make("random", n_states=3)
    data = json.loads(g._to_json())
    data["initial"] = "uniform"
    path = tmp_path / "u.json"
    path.write_text(json.dumps(data))
    loaded = load_game(path)
    np.testing.assert_array_equal(loaded.initial, np.full(3, 1 / 3))
    assert loaded == g


def test_malformed_npz(tmp_path: Path) -> None:
    g = small_game()
    good = tmp_path / "good.npz"
    g.save(good)
    with np.load(good) as npz:
        arrays = {k: npz[k] for k in npz.files}

    def write(name: str, **content: np.ndarray) -> Path:
        path = tmp_path / name
        with open(path, "wb") as fh:
            np.savez(fh, **content)  # type: ignore[arg-type]
        return path

    path = write("no_rewards.npz", **{k: v for k, v in arrays.items() if k != "rewards"})
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": missing field 'rewards'"):
        load_game(path)
    path = write("no_meta.npz", **{k: v for k, v in arrays.items() if k != "meta"})
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": missing field 'meta'"):
        load_game(path)
    meta = json.loads(str(arrays["meta"]))
    meta["version"] = 7
    path = write("v7.npz", **{**arrays, "meta": np.array(json.dumps(meta))})
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": unknown format version 7"):
        load_game(path)
    path = write("shape.npz", **{**arrays, "initial": np.ones(3) / 3})
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": initial: must have shape"):
        load_game(path)
    path = write("dtype.npz", **{**arrays, "rewards": np.full(g.rewards.shape, "x")})
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": field 'rewards' must be a numeric array"):
        load_game(path)
    path = write("extra.npz", **{**arrays, "bonus": np.ones(2)})
    with pytest.raises(ValueError, match=re.escape(str(path)) + r": unknown field\(s\) 'bonus'"):
        load_game(path)
    path = tmp_path / "garbage.npz"
    path.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": unreadable npz"):
        load_game(path)


def test_documented_example_loads() -> None:
    """The complete JSON example of docs/game-format.md loads, and is exactly the built-in matching
    pennies."""
    blocks = re.findall(r"```json\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)
    assert len(blocks) == 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "example.json"
        path.write_text(blocks[0], encoding="utf-8")
        game = load_game(path)
    assert_identical(game, builtin.make("matching_pennies"))


# --------------------------------------------------------------------------------------------------
# The file format apart from the model (are_ref.game_format)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_the_format_module_reads_back_the_fields_it_writes(tmp_path: Path, suffix: str) -> None:
    """write_game_file / read_game_file know files, not games: the fields come back exactly, and Game accepts them."""
    from are_ref.game_format import read_game_file, write_game_file

    game = small_game(name="g", agent_names=("row", "col"))
    fields = game._file_fields()
    path = tmp_path / f"g{suffix}"
    write_game_file(path, fields)
    back = read_game_file(path)
    assert set(back) == set(fields)
    for key in ("gamma", "initial", "rewards", "transitions"):
        np.testing.assert_array_equal(back[key], fields[key])
    assert Game(**back) == game
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # written atomically: no temporary left


def test_the_format_module_refuses_an_unknown_suffix_before_writing(tmp_path: Path) -> None:
    from are_ref.game_format import write_game_file

    with pytest.raises(ValueError, match="unknown game file suffix '.txt'"):
        write_game_file(tmp_path / "g.txt", small_game()._file_fields())
    assert list(tmp_path.iterdir()) == []
